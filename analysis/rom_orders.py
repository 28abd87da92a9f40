"""Which ROM structure controls the plant best: MPC-ROM with the shipped ROM, the first-order
least-squares ROM and the higher-order least-squares fits, on the EnergyPlus plant, on the July
selection cases of the generator's closed-loop selection (never a test day).

The generator measures the higher orders' free runs (they are candidates for ``rom.json`` with
``--higher-orders``, which ``make data`` passes: the shipped Tampa ROM is the (3,3) fit). MPC-ROM
plans with any order (:mod:`torchrl_bldg.building.rom_lagged`), so this runs each
structure's MPC-ROM on the plant, with the cases, controller and scoring of
:func:`torchrl_bldg.generation.selection.plant_costs`, and says whether a structure that meets
the free-run target also controls the plant at least as well as the first-order least-squares
ROM (the ROM criterion of the plant goals).

    python -m analysis.rom_orders                 # writes analysis/rom_orders.json
    python -m analysis.rom_orders --orders 2,2    # a subset; --workers 2 runs two plant days at once

The README block ``rom_orders`` is generated from the JSON (``python -m analysis.readme_tables``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "analysis" / "rom_orders.json"
#: where the fitted ROMs are written (``ls-<n_a>-<n_b>.json``: what ``recipes/evaluate.py mpc.rom=…`` takes)
DEFAULT_ROM_DIR = Path("outputs") / "rom_orders"
#: the structures compared besides the shipped ROM and the first-order least squares
DEFAULT_ORDERS: tuple[tuple[int, int], ...] = ((2, 2), (3, 3))
REFERENCE = "ls"


def parse_orders(items: list[str]) -> list[tuple[int, int]]:
    out = []
    for it in items:
        try:
            na, nb = (int(x) for x in it.replace(" ", "").split(","))
        except ValueError:
            raise SystemExit(f"--orders: {it!r} is not N_A,N_B (e.g. 2,2)") from None
        if na < 1 or nb < 1 or (na, nb) == (1, 1):
            raise SystemExit(f"--orders: {it!r}: give a higher order (n_a, n_b >= 1, not 1,1: that is `ls`)")
        out.append((na, nb))
    return out


def candidates(ds, orders: list[tuple[int, int]]) -> dict[str, Any]:
    """``{name: ARXParams}``: the shipped ROM, the first-order LS fit and the LS fit of each order
    (an order the shipped ROM already is, fitted by least squares, is that row: not fitted twice)."""
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.generation.identify import HIGHER_ORDER_METHODS, fit_rom, method_order

    shipped = ARXParams.load(Path(ds.folder) / "rom.json")
    method = shipped.metrics.get("method", "?")
    out = {f"shipped ({method})": shipped, REFERENCE: fit_rom(ds, method="ls")[0]}
    for na, nb in orders:
        if method in HIGHER_ORDER_METHODS and method_order(method) == (na, nb):
            continue
        out[f"ls {na},{nb}"] = fit_rom(ds, na, nb, "ls")[0]
    return out


def verdict(rows: dict[str, dict[str, Any]], target: float) -> str:
    """One sentence: the best structure on the plant among those meeting the target, against ``ls``."""
    ref = rows[REFERENCE]["mean_cost"]
    meets = {n: r for n, r in rows.items() if r["meets_target"] and np.isfinite(r["mean_cost"])}
    if not meets:
        return f"No structure measured meets the {target} K free-run target."
    best = min(meets, key=lambda n: meets[n]["mean_cost"])
    c = meets[best]["mean_cost"]
    rel = 100.0 * (c / ref - 1.0)
    side = "at least as good as" if c <= ref else "worse than"
    return (
        f"Among the structures meeting the {target} K free-run target, `{best}` controls the plant best: mean "
        f"daily cost {c:.2f} against {ref:.2f} for the first-order least-squares ROM ({rel:+.1f} %), i.e. {side} "
        "it on these training-day cases."
    )


def save_rom(ds, params, path: Path) -> dict[str, str]:
    """Write ``params`` as ``path`` (``mpc.rom=`` of an evaluation) and as the ``rom.json`` of a
    dataset folder beside it (``path`` without ``.json``: ``task.dataset=`` / ``env.dataset=`` of
    any recipe, e.g. to train on that ROM). An existing folder is kept when its ROM is the same fit
    (a rerun), refused otherwise."""
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.generation.refine import write_with_rom

    params.save(path)
    folder = path.with_suffix("")
    if (folder / "rom.json").is_file():
        old = ARXParams.load(folder / "rom.json")
        if not all(np.array_equal(getattr(old, k), getattr(params, k)) for k in ("a", "b", "offset")):
            raise FileExistsError(f"{folder} holds another ROM; remove it to write this fit")
    else:
        write_with_rom(ds, params, folder)
    return {"rom_file": str(path), "dataset": str(folder)}


def rom_file_name(name: str) -> str:
    """``"ls 3,3"`` → ``"ls-3-3.json"``."""
    return name.replace(" ", "-").replace(",", "-") + ".json"


def run(
    orders: list[tuple[int, int]], days, workers: int, rom_dir: Path | None = DEFAULT_ROM_DIR, progress: bool = True
) -> dict[str, Any]:
    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.generation import selection as sel
    from torchrl_bldg.generation.fitting import FREE_RUN_TARGET_K

    ds = BuildingDataset.default()
    cands = candidates(ds, orders)
    saved = {}
    if rom_dir is not None:
        Path(rom_dir).mkdir(parents=True, exist_ok=True)
        for name, p in cands.items():
            if not name.startswith("shipped"):
                saved[name] = save_rom(ds, p, Path(rom_dir) / rom_file_name(name))
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    record = sel.plant_costs(ds, cands, sel.SelectOptions(days=days, workers=workers), progress=progress)
    rows = {}
    for name, p in cands.items():
        fr = [float(x) for x in p.metrics["free_run_24h_rmse_K"]]
        c = record["candidates"][name]
        rows[name] = {
            "n_a": p.n_a,
            "n_b": p.n_b,
            "free_run_24h_rmse_K": fr,
            "worst_free_run_K": max(fr),
            "meets_target": max(fr) <= FREE_RUN_TARGET_K,
            "mean_cost": c["mean_cost"],
            "cases": {r["case"]: r.get("cost") for r in c["cases"]},
            "errors": c["errors"],
            "mpc_fallbacks": c["mpc_fallbacks"],
            "wall_s": c["wall_s"],
            **saved.get(name, {}),
        }
    return {
        "what": "MPC-ROM of each ROM structure on the EnergyPlus plant over the closed-loop selection cases",
        "command": "python -m analysis.rom_orders " + " ".join(f"--orders {a},{b}" for a, b in orders),
        "target_K": FREE_RUN_TARGET_K,
        "reference": REFERENCE,
        "selection": {k: record[k] for k in ("days", "dr_seed", "lead_days", "cases", "controller", "solver")},
        "rows": rows,
        "verdict": verdict(rows, FREE_RUN_TARGET_K),
        "wall_s": round(time.perf_counter() - t0, 1),
        "workers": workers,
        "load_avg_1min": {"start": round(load0, 2), "end": round(os.getloadavg()[0], 2)},
    }


def _cost(x: float | None) -> str:
    return f"{x:.1f}" if x is not None and np.isfinite(x) else "failed"


def md_table(d: dict[str, Any]) -> str:
    """The markdown table of a record (README block ``rom_orders``)."""
    rows, cases = d["rows"], d["selection"]["cases"]
    ref = rows[d["reference"]]["mean_cost"]
    head = (
        "| ROM | n_a, n_b | free-run RMSE per zone [K] | ≤ "
        f"{d['target_K']} K | plant cost, mean | vs `{d['reference']}` | "
        + " | ".join(f"`{c}`" for c in cases)
        + " | MPC fallbacks |"
    )
    lines = [head, "|---" * (7 + len(cases)) + "|"]
    for name, r in rows.items():
        mean = r["mean_cost"]
        cells = [_cost(r["cases"].get(c)) for c in cases]
        lines.append(
            f"| `{name}` | {r['n_a']}, {r['n_b']} | {', '.join(f'{x:.3f}' for x in r['free_run_24h_rmse_K'])} | "
            f"{'yes' if r['meets_target'] else 'no'} | "
            + (f"{mean:.2f} | {mean / ref:.3f}× | " if np.isfinite(mean) else "— | — | ")
            + " | ".join(cells)
            + f" | {r['mpc_fallbacks']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m analysis.rom_orders",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--orders",
        action="append",
        default=None,
        help="a higher order N_A,N_B to compare (repeat the option; default: 2,2 and 3,3)",
    )
    ap.add_argument("--days", default="7/11,7/19,7/27", help="July selection days, MONTH/DAY comma-separated")
    ap.add_argument("--workers", type=int, default=1, help="plant days run at once (processes)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the JSON written")
    ap.add_argument(
        "--rom-dir", type=Path, default=DEFAULT_ROM_DIR, help="where the fitted ROMs are written (ls-N_A-N_B.json)"
    )
    args = ap.parse_args(argv)
    from torchrl_bldg.generation.selection import parse_days

    orders = parse_orders(args.orders) if args.orders else list(DEFAULT_ORDERS)
    d = run(orders, parse_days(args.days), args.workers, args.rom_dir)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(d, indent=1) + "\n")
    tmp.replace(args.out)
    print(md_table(d))
    print(d["verdict"])
    print(json.dumps({"verdict": d["verdict"], "wall_s": d["wall_s"]}))
    failed = [n for n, r in d["rows"].items() if r["errors"]]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
