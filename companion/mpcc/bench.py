"""Benchmark of the GP-MPCC: solve-step times, build time, closed-loop tracking.

    python -m companion.mpcc.bench                 # everything (about 3-4 minutes)
    python -m companion.mpcc.bench --steps 120 --no-compile-timing

Scenario (thesis ch. 3): the lemniscate (half-width 4 m, 1 m altitude, 20.98 m) from rest at
``s = 0``, one obstacle of radius 0.3 m at the crossing point, r_quad = 0.325 m, Gaussian
chance constraints (delta = 0.05); the vehicle is the nominal model itself with the 0.08 s
attitude delay (:mod:`companion.mpcc.sim`), the winds are a constant 1 m/s^2 along +x plus
0.1 m/s^2 noise (config/wind/constant.toml) and a synthetic x-fan; "GP" is a map of that wind
(:func:`companion.mpcc.sim.synthetic_gp`; 30 inducing points, the solver's slot).

For each step of the wind cases the same OCP instance (state, parameters, bounds) is also
solved by CasADi + ipopt, warm-started from ipopt's own previous solution shifted (primal and
dual), so both solvers' times come from the same run. Wall times and the solving thread's CPU
times are printed: the machine is shared, wall-time tails show the neighbours.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from companion.config import load_vehicle
from companion.embedded import default_vehicle
from companion.gp.model import GPMap
from companion.model.quadrotor import NominalModel, hover_state
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE
from companion.mpcc.controller import MpccController, sqp_options, structure_of
from companion.mpcc.ocp import NXA, MpccOcp
from companion.mpcc.sim import (
    Wind,
    constant_wind,
    fan_wind,
    obstacle_clearance,
    path_distance,
    simulate,
    synthetic_gp,
)
from companion.mpcc.solver import (
    IpoptSolver,
    SolveResult,
    SqpSolver,
    build,
    generate,
    shift_plan,
)
from companion.path.paths import Lemniscate

FloatArray = Any


class ShadowedSqp(SqpSolver):
    """The SQP, with ipopt solving every ``every``-th instance too (times recorded)."""

    def __init__(self, ocp: MpccOcp, ipopt: IpoptSolver | None, every: int, **kw: Any) -> None:
        super().__init__(ocp, **kw)
        self.ipopt = ipopt
        self.every = every
        self.calls = 0
        self.ipopt_ms: list[float] = []
        self.ipopt_cpu_ms: list[float] = []
        self.ipopt_iters: list[int] = []
        self.ipopt_fail = 0
        self._w_ip: FloatArray | None = None

    def solve(
        self, w0: Any, lam0: Any, p_global: Any, p_stage: Any, lbw: Any, ubw: Any, **kw: Any
    ) -> SolveResult:
        res = super().solve(w0, lam0, p_global, p_stage, lbw, ubw, **kw)
        self.calls += 1
        if self.ipopt is not None and self.calls % self.every == 0:
            warm = w0.copy() if self._w_ip is None else shift_plan(self.ocp, self._w_ip, 1)
            warm[:NXA] = lbw[:NXA]
            r = self.ipopt.solve(warm, p_global, p_stage, lbw, ubw)
            self.ipopt_ms.append(r.solve_ms)
            self.ipopt_cpu_ms.append(r.cpu_ms)
            self.ipopt_iters.append(r.iterations)
            if r.success:
                self._w_ip = r.w
            else:
                self.ipopt_fail += 1
        return res

    def reset_shadow(self) -> None:
        """Forget the ipopt warm start and the records."""
        self.calls = 0
        self.ipopt_ms, self.ipopt_cpu_ms, self.ipopt_iters = [], [], []
        self.ipopt_fail = 0
        self._w_ip = None
        if self.ipopt is not None:
            self.ipopt.reset()


def _pct(data: Sequence[float]) -> str:
    if not data:
        return "-"
    a = np.asarray(data)
    return (
        f"{np.median(a):7.2f} {np.percentile(a, 95):7.2f} {np.percentile(a, 99):7.2f} "
        f"{np.max(a):7.2f}"
    )


def run_case(
    solver: ShadowedSqp,
    model: NominalModel,
    path: Lemniscate,
    config: MpccConfig,
    wind: Wind | None,
    gp: GPMap | None,
    steps: int,
    noise: float,
) -> dict[str, Any]:
    """One closed-loop run; returns its figures."""
    solver.reset_shadow()
    ctrl = MpccController(path, model, config, gp=gp, obstacles=[THESIS_OBSTACLE], solver=solver)
    x0 = hover_state(path.position(0.0))
    res = simulate(ctrl, model, x0, steps, wind=wind, noise_std=noise, seed=1)
    d = path_distance(path, res.X[:, 0:3])
    st = ctrl.stats
    return {
        "solve_ms": st.solve_ms,
        "solve_cpu_ms": st.solve_cpu_ms,
        "iterations": float(np.mean(st.iterations)),
        "ipopt_ms": solver.ipopt_ms,
        "ipopt_cpu_ms": solver.ipopt_cpu_ms,
        "ipopt_iters": float(np.mean(solver.ipopt_iters)) if solver.ipopt_iters else 0.0,
        "ipopt_fail": solver.ipopt_fail,
        "contour_rmse": float(np.sqrt(np.mean(d**2))),
        "contour_max": float(np.max(d)),
        "pred1": ctrl.predictions.rmse(1),
        "predN": ctrl.predictions.rmse(ctrl.N),
        "pred_all": ctrl.predictions.rmse(),
        "clearance": float(
            np.min(obstacle_clearance(res.X, THESIS_OBSTACLE.centre, THESIS_OBSTACLE.radius))
        )
        - config.r_quad,
        "progress": ctrl.progress,
        "failures": st.failures,
        "fallbacks": st.fallbacks,
        "deadline_misses": st.deadline_misses,
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.mpcc.bench", description=__doc__)
    p.add_argument("--steps", type=int, default=280, help="control steps per run (20 Hz)")
    p.add_argument("--ipopt-every", type=int, default=1, help="shadow every n-th solve")
    p.add_argument("--no-compile-timing", action="store_true", help="skip the fresh compile")
    args = p.parse_args(argv)

    vehicle = load_vehicle(default_vehicle())
    model = NominalModel.from_vehicle(vehicle)
    path = Lemniscate(half_width=4.0, z=1.0)
    config = MpccConfig()
    load = os.getloadavg()
    print(
        f"GP-MPCC benchmark: N = {config.horizon}, dt = {config.dt} s, lemniscate "
        f"{path.length:.2f} m, obstacle r = 0.3 m at (0, 0), {os.cpu_count()} cores, "
        f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}"
    )
    t0 = time.perf_counter()
    ocp = MpccOcp(path, structure_of(config))
    t_sym = time.perf_counter() - t0
    t0 = time.perf_counter()
    generate(ocp)
    t_gen = time.perf_counter() - t0
    if not args.no_compile_timing:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            build(ocp, FsPath(tmp))
            t_cc = time.perf_counter() - t0
        print(
            f"build: symbolic OCP {t_sym:.2f} s, C code generation {t_gen:.2f} s, "
            f"compile {t_cc:.1f} s (gcc -O2, one time; cached by source hash)"
        )
    lib = build(ocp)
    print(f"compiled solver: {lib}")
    ipopt = IpoptSolver(ocp, max_iter=config.max_iter)
    solver = ShadowedSqp(ocp, ipopt, args.ipopt_every, options=sqp_options(config))
    plain = ShadowedSqp(ocp, None, 1, options=sqp_options(config))

    wc = constant_wind(1.0, 0.0)
    fan = fan_wind()
    gp_c = synthetic_gp(wc, constant=True)
    gp_f = synthetic_gp(fan)
    # the ipopt shadow runs inside the control step: lift the deadline there, or every step
    # would count as a miss and fly the fallback
    shadowed = replace(config, deadline_s=10.0)
    cases: list[tuple[str, ShadowedSqp, MpccConfig, Wind | None, GPMap | None, float]] = [
        ("no wind, no GP", plain, config, None, None, 0.0),
        ("const wind, no GP", solver, shadowed, wc, None, 0.1),
        ("const wind, GP", solver, shadowed, wc, gp_c, 0.1),
        ("x-fan, no GP", plain, config, fan, None, 0.1),
        ("x-fan, GP", plain, config, fan, gp_f, 0.1),
        ("const wind, GP, SQP to convergence", plain, replace(config, rti=False), wc, gp_c, 0.1),
    ]
    rows = []
    for name, sv, cfg, wind, gp, noise in cases:
        t0 = time.perf_counter()
        out = run_case(sv, model, path, cfg, wind, gp, args.steps, noise)
        out["wall_s"] = time.perf_counter() - t0
        rows.append((name, out))
        print(f"  ran {name!r} in {out['wall_s']:.1f} s", flush=True)

    print(f"\nsolve-step times [ms] over {args.steps} steps        median     p95     p99     max")
    for name, out in rows:
        label = "SQP-RTI (HPIPM)" if "convergence" not in name else "SQP converged"
        print(f"  {label:18s} {name:36s} wall {_pct(out['solve_ms'])}")
        print(f"  {'':18s} {'':36s} cpu  {_pct(out['solve_cpu_ms'])}  ({out['iterations']:.1f} it)")
        if out["ipopt_ms"]:
            print(f"  {'CasADi+ipopt warm':18s} {name:36s} wall {_pct(out['ipopt_ms'])}")
            print(
                f"  {'':18s} {'':36s} cpu  {_pct(out['ipopt_cpu_ms'])}  "
                f"({out['ipopt_iters']:.1f} it, {out['ipopt_fail']} failed)"
            )
    print(
        "\nclosed loop (nominal model + 0.08 s delay)   contour RMSE / max [m]   "
        "prediction RMSE 1-step / N-step / all [m]   clearance [m]   progress [m]   "
        "failures / fallbacks / deadline misses"
    )
    for name, out in rows:
        print(
            f"  {name:36s} {out['contour_rmse']:.3f} / {out['contour_max']:.3f}          "
            f"{out['pred1']:.4f} / {out['predN']:.3f} / {out['pred_all']:.3f}"
            f"            {out['clearance']:+.3f}        {out['progress']:.1f}"
            f"         {out['failures']} / {out['fallbacks']} / {out['deadline_misses']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
