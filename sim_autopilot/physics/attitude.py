"""Inner-loop attitude truth: first order plus transport delay per axis (thesis eq. 1-9).

``phidot = (k_phi * phi_d(t - beta) - phi) / tau_phi`` (and the same for pitch);
``psidot = psidot_d`` (yaw integrates the commanded yaw rate, no lag, as eq. 1-6).

Discretisation: the commands are held constant over a physics step (zero-order hold), so the
first-order lag is advanced with its exact solution
``phi+ = phi e^(-dt/tau) + k phi_d (1 - e^(-dt/tau))``; a step response therefore equals the
closed form ``k (1 - exp(-(t - beta) / tau))`` at every physics step. The delay ``beta`` is
quantised to ``n = round(beta / dt)`` physics steps (a ring buffer of the last n commands);
with the default 400 Hz step the thesis' 0.08 s is exactly 32 steps.

Effects that act here (sim_autopilot/physics/effects.py): ``attitude_bias`` adds a constant to
the attained roll and pitch (the lag's target becomes ``k phi_d + bias``); ``rate_limit``
bounds ``|phidot|`` and ``|thetadot|``; ``attitude_response`` replaces the first-order lag by a
second-order loop (natural frequency, damping) towards the same target.

On the ground the airframe sits level on its legs: roll and pitch are held at 0 and yaw does
not turn; the delay line still records the commands.
"""

from __future__ import annotations

import math

from sim_autopilot.config import AttitudeTruth, EffectsConfig
from sim_autopilot.physics import effects as fx
from sim_autopilot.physics.frames import wrap_angle


class AttitudeLoop:
    """State and step of the attitude truth: roll, pitch, yaw [rad] in the Z-X-Y ENU/FLU convention.

    ``step`` advances one physics step ``dt`` [s] with commands roll, pitch [rad] and yaw rate
    [rad/s]; the attained angles are the attributes ``roll``, ``pitch``, ``yaw`` (yaw wrapped
    to (-pi, pi]) and their mean rates over the last step ``roll_rate``, ``pitch_rate``,
    ``yaw_rate`` [rad/s].
    """

    __slots__ = (
        "_buf_pitch",
        "_buf_roll",
        "_decay_pitch",
        "_decay_roll",
        "_delay_steps",
        "_dt",
        "_gain_pitch",
        "_gain_roll",
        "_head",
        "_max_step",
        "_offset_pitch",
        "_offset_roll",
        "_second",
        "_target_pitch",
        "_target_roll",
        "_v_pitch",
        "_v_roll",
        "pitch",
        "pitch_rate",
        "roll",
        "roll_rate",
        "yaw",
        "yaw_rate",
    )

    def __init__(
        self,
        cfg: AttitudeTruth,
        effects: EffectsConfig,
        dt: float,
        yaw: float = 0.0,
    ) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt = {dt!r}: must be > 0 s")
        self._dt = dt
        self._delay_steps = round(cfg.delay / dt)
        self._buf_roll = [0.0] * self._delay_steps
        self._buf_pitch = [0.0] * self._delay_steps
        self._head = 0
        self._decay_roll = math.exp(-dt / cfg.tau_roll)
        self._decay_pitch = math.exp(-dt / cfg.tau_pitch)
        self._gain_roll = cfg.k_roll * (1.0 - self._decay_roll)
        self._gain_pitch = cfg.k_pitch * (1.0 - self._decay_pitch)
        bias = effects.attitude_bias
        bias_roll = bias.roll if bias.enabled else 0.0
        bias_pitch = bias.pitch if bias.enabled else 0.0
        self._offset_roll = bias_roll * (1.0 - self._decay_roll)
        self._offset_pitch = bias_pitch * (1.0 - self._decay_pitch)
        rl = effects.rate_limit
        self._max_step = fx.rate_limit_step(rl.max_rate, dt) if rl.enabled else math.inf
        ar = effects.attitude_response
        self._second = (
            fx.second_order_step(ar.natural_frequency, ar.damping, dt) if ar.enabled else None
        )
        self._target_roll = (cfg.k_roll, bias_roll)
        self._target_pitch = (cfg.k_pitch, bias_pitch)
        self._v_roll = 0.0
        self._v_pitch = 0.0
        self.roll = 0.0
        self.pitch = 0.0
        self.yaw = wrap_angle(yaw)
        self.roll_rate = 0.0
        self.pitch_rate = 0.0
        self.yaw_rate = 0.0

    @property
    def delay_steps(self) -> int:
        """The transport delay in physics steps, ``round(delay / dt)``."""
        return self._delay_steps

    def hold_level(self) -> None:
        """Set roll and pitch to 0 and all rates to 0 (the airframe stands on the ground)."""
        self.roll = self.pitch = 0.0
        self.roll_rate = self.pitch_rate = self.yaw_rate = 0.0
        self._v_roll = self._v_pitch = 0.0

    def step(self, roll_cmd: float, pitch_cmd: float, yaw_rate_cmd: float, grounded: bool) -> None:
        """Advance one step with commands held over it; ``grounded`` holds the airframe level."""
        n = self._delay_steps
        if n:
            h = self._head
            roll_d = self._buf_roll[h]
            pitch_d = self._buf_pitch[h]
            self._buf_roll[h] = roll_cmd
            self._buf_pitch[h] = pitch_cmd
            h += 1
            self._head = 0 if h == n else h
        else:
            roll_d = roll_cmd
            pitch_d = pitch_cmd
        if grounded:
            self.roll_rate = self.pitch_rate = self.yaw_rate = 0.0
            self.roll = 0.0
            self.pitch = 0.0
            self._v_roll = self._v_pitch = 0.0
            return
        if self._second is not None:
            self._second_order(self._second, roll_d, pitch_d, yaw_rate_cmd)
            return
        roll = self.roll
        pitch = self.pitch
        # exact zero-order-hold step of the first-order lag toward k*cmd + bias
        d_roll = self._gain_roll * roll_d + self._offset_roll - (1.0 - self._decay_roll) * roll
        d_pitch = (
            self._gain_pitch * pitch_d + self._offset_pitch - (1.0 - self._decay_pitch) * pitch
        )
        lim = self._max_step
        if d_roll > lim:
            d_roll = lim
        elif d_roll < -lim:
            d_roll = -lim
        if d_pitch > lim:
            d_pitch = lim
        elif d_pitch < -lim:
            d_pitch = -lim
        dt = self._dt
        self.roll = roll + d_roll
        self.pitch = pitch + d_pitch
        self.roll_rate = d_roll / dt
        self.pitch_rate = d_pitch / dt
        self._turn(yaw_rate_cmd)

    def _turn(self, yaw_rate_cmd: float) -> None:
        """Yaw integrates the commanded rate over one step (wrapped to (-pi, pi])."""
        self.yaw_rate = yaw_rate_cmd
        yaw = self.yaw + yaw_rate_cmd * self._dt
        if yaw > math.pi:
            yaw -= math.tau
        elif yaw <= -math.pi:
            yaw += math.tau
        self.yaw = yaw

    def _second_order(
        self,
        step: tuple[tuple[float, float, float], tuple[float, float, float]],
        roll_d: float,
        pitch_d: float,
        yaw_rate_cmd: float,
    ) -> None:
        """One exact step of the second-order loop (``attitude_response``), rate clipped."""
        lim = self._max_step / self._dt
        dt = self._dt
        k, b = self._target_roll
        y = self.roll
        self.roll, self._v_roll = _advance(step, y, self._v_roll, k * roll_d + b, lim)
        self.roll_rate = (self.roll - y) / dt
        k, b = self._target_pitch
        y = self.pitch
        self.pitch, self._v_pitch = _advance(step, y, self._v_pitch, k * pitch_d + b, lim)
        self.pitch_rate = (self.pitch - y) / dt
        self._turn(yaw_rate_cmd)


def _advance(
    step: tuple[tuple[float, float, float], tuple[float, float, float]],
    y: float,
    v: float,
    u: float,
    lim: float,
) -> tuple[float, float]:
    """(angle, rate) after one exact second-order step towards ``u``, rate clipped to lim."""
    (p11, p12, g1), (p21, p22, g2) = step
    return p11 * y + p12 * v + g1 * u, max(-lim, min(lim, p21 * y + p22 * v + g2 * u))
