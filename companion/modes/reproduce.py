"""``companion reproduce TABLE``: regenerate the thesis' tables from a seed.

    companion reproduce table-1-1|table-1-3       # sysid routines flown and fitted
    companion reproduce table-2-1|table-2-2|table-2-3   # one run makes all three (chapter 2)
    companion reproduce table-3-2 [--flights 50]  # GP-MPCC flights (+ chance-constraint check)
    companion reproduce all

Each writes markdown next to the thesis' numbers and JSON into ``--out`` (default
``results/reproduce-<table>-<date-time>``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from companion.errors import UsageError
from companion.modes import reproduce_ch2, reproduce_ch3
from companion.modes.reproduce_ch1 import ReproduceOptions, run_reproduce

TABLES = ("table-1-1", "table-1-3", "table-2-1", "table-2-2", "table-2-3", "table-3-2", "all")


def reproduce(
    table: str,
    out: Path,
    seed: int,
    quick: bool,
    flights: int,
    progress: bool = True,
    paths: Mapping[str, Path] | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Regenerate ``table`` (see :data:`TABLES`) into ``out``; returns a summary.

    ``paths`` may give the chapter-1 ``emulator`` truth and the companion's prior ``vehicle``
    (default: the bundled files); ``force`` overwrites chapter-1 flight logs in ``out``.
    """
    if table not in TABLES:
        raise UsageError(f"table {table!r}: allowed {list(TABLES)}")
    out.mkdir(parents=True, exist_ok=True)
    done: dict[str, Any] = {"mode": "reproduce", "table": table, "seed": seed, "out": str(out)}
    if table in ("table-1-1", "table-1-3", "all"):
        which = "table-1-3" if table == "all" else table
        chapter1: dict[str, Any] = dict(paths or {})
        _, summary = run_reproduce(
            ReproduceOptions(
                table=which,
                out=out / "chapter1",
                seed=seed,
                quick=quick,
                progress=progress,
                force=force,
                **chapter1,
            ),
            say=print,
        )
        done["chapter1"] = summary
    if table.startswith("table-2") or table == "all":
        done["chapter2"] = reproduce_ch2.reproduce_chapter2(
            out / "chapter2", seed, quick, progress=progress
        )
    if table in ("table-3-2", "all"):
        folder = out / "chapter3"
        rows = reproduce_ch3.table_3_2(folder, seed)
        mc = reproduce_ch3.chance_check(folder / "chance", flights, seed) if flights else None
        (folder / "chapter3.json").write_text(
            json.dumps({"table_3_2": rows, "chance": mc}, indent=2) + "\n"
        )
        (folder / "chapter3.md").write_text(reproduce_ch3.markdown(rows, mc, seed))
        done["chapter3"] = str(folder / "chapter3.md")
    return done
