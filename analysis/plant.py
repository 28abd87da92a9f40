"""How the controllers hold on the EnergyPlus plant (PROBLEM.md §7 "Model mismatch"): the ROM →
EnergyPlus table, the plant goals and the cost by re-identification round.

Every controller is designed or trained on the ROM; on the plant it meets the model's errors.
:func:`md_rom_to_plant` tabulates each controller's EnergyPlus cost over its ROM cost on the same
cases (a learner with seeds: the ratio of its seed means, with the interval of
:func:`analysis.stats.stratified_bootstrap_ci` paired by seed and case). :func:`plant_goal_sentences`
judges the best learner on the plant (the lowest mean EnergyPlus cost per day type) against the
plant goals (:data:`PLANT_GOALS`) with the interval rule of :func:`analysis.stats.goal_verdict`,
and says by how much a goal is missed. :func:`refit_rounds` / :func:`plot_rounds` give the plant
cost of ``ES→DPC`` (round 0) and of its re-identified rounds ``ES→DPC (refit k)``
(``recipes/plant_refine.py``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from .sources import order_controllers
from .stats import PLANT_OVER_ROM, goal_verdict, has_seeds, interval

DAY_TYPES = (("dr", "DR"), ("non_dr", "non-DR"))
#: the plant goals of the best learner: (name, reference row or PLANT_OVER_ROM, upper bound)
PLANT_GOALS = (
    ("≤ 0.90× MPC-ROM", "MPC-ROM", 0.90),
    ("no more than MPC-ROM-OF", "MPC-ROM-OF", 1.0),
    ("plant cost ≤ 1.10× its own ROM cost", PLANT_OVER_ROM, 1.10),
)
ROUND = re.compile(r"^ES→DPC \(refit (?P<k>[0-9]+)\)$")
#: an MPC on the re-identified ROM of round k (``make reproduce``'s REFIT_MPC evaluation)
REFIT_MPC = re.compile(r"^(?P<mpc>MPC-ROM(?:-OF)?) \(refit (?P<k>[0-9]+)\)$")
#: MPC-ROM planning with a least-squares ROM (``mpc.rom=``, the fits of ``python -m analysis.rom_orders``)
STRUCTURE_MPC = re.compile(r"^(?P<mpc>MPC-ROM(?:-OF)?) \(ls(?: (?P<na>[0-9]+),(?P<nb>[0-9]+))?\)$")


def _ratio(res: dict, name: str, key: str, ref: str) -> tuple[float | None, tuple[float, float] | None]:
    """``(ratio, interval)`` of ``name`` on EnergyPlus over ``ref`` (a row, or its own ROM cost)."""
    ep, rom = res.get("energyplus", {}), res.get("rom", {})
    row = ep.get(name)
    if row is None:
        return None, None
    if ref == PLANT_OVER_ROM:
        if has_seeds(row) and PLANT_OVER_ROM in row:
            return float(row[PLANT_OVER_ROM][key]), interval(res, "energyplus", name, key, ref=PLANT_OVER_ROM)
        den = (rom.get(name) or {}).get(key)
    else:
        den = (ep.get(ref) or {}).get(key)
        if has_seeds(row):
            return (float(row[key] / den) if den else None), interval(res, "energyplus", name, key, ref=ref)
    if not den or not math.isfinite(den) or not math.isfinite(row[key]):
        return None, None
    return float(row[key] / den), None


def _fmt(r: float, ci: tuple[float, float] | None) -> str:
    return f"{r:.3f}×" + (f" [{ci[0]:.3f}–{ci[1]:.3f}]" if ci else "")


#: learners trained on another ROM than the dataset's (re-identified rounds, a higher-order fit)
OTHER_ROM = re.compile(r"\((refit [0-9]+|ls( [0-9]+,[0-9]+)?)\)$")


def _rom_reference(res: dict, name: str) -> str:
    """Which ROM a learner's plant/ROM ratio divides by: ``"own ROM"`` (the one it was trained on,
    ``analysis.report --own-rom``) or ``"shipped ROM"`` (Table III's ROM plant)."""
    row = (res.get("energyplus") or {}).get(name) or {}
    return (row.get(PLANT_OVER_ROM) or {}).get("reference", "shipped ROM")


def plant_goal_sentences(res: dict, learners: tuple[str, ...]) -> list[str]:
    """One sentence per plant goal and day type for the best learner on EnergyPlus (its mean)."""
    ep = res.get("energyplus")
    if not ep:
        return ["- **not measured**: the evaluation has no EnergyPlus plant (`plant=both`)."]
    present = [n for n in learners if n in ep]
    if not present:
        return ["- **not measured**: no learned policy was evaluated on EnergyPlus."]
    lines = []
    for key, label in DAY_TYPES:
        best = min(present, key=lambda n: ep[n][key])
        for goal, ref, upper in PLANT_GOALS:
            r, ci = _ratio(res, best, key, ref)
            if r is None:
                what = "its ROM cost" if ref == PLANT_OVER_ROM else ref
                lines.append(f"- {label} days, best learner ({best}) {goal} — **not measured** (needs {what}).")
                continue
            verdict = goal_verdict(ci or r, upper=upper)
            miss = "" if verdict == "met" else f"; {100 * (r / upper - 1):+.1f} % against the goal"
            note = ""
            if ref == PLANT_OVER_ROM and _rom_reference(res, best) == "own ROM":
                note = " (on the ROM it was trained on)"
            elif ref == PLANT_OVER_ROM and OTHER_ROM.search(best):
                note = " (against the shipped ROM: the ROM it was trained on was not evaluated)"
            lines.append(f"- {label} days, best learner ({best}) {goal}{note} — **{verdict}: {_fmt(r, ci)}**{miss}.")
    return lines


def md_rom_to_plant(res: dict) -> str:
    """Every controller on both plants: ROM cost, EnergyPlus cost and their ratio, per day type."""
    rom, ep = res.get("rom", {}), res.get("energyplus", {})
    names = order_controllers(n for n in ep if n in rom)
    head = ["controller", "DR ROM", "DR EnergyPlus", "DR EP/ROM", "non-DR ROM", "non-DR EnergyPlus", "non-DR EP/ROM"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    own_rows = res.get("own_rom") or {}
    for n in names:
        own = _rom_reference(res, n) == "own ROM" and n in own_rows
        cells = [n + (" (own ROM)" if own else "")]
        for key, _ in DAY_TYPES:
            r, ci = _ratio(res, n, key, PLANT_OVER_ROM)
            base = own_rows[n][key] if own else rom[n][key]
            cells += [f"{base:.2f}", f"{ep[n][key]:.2f}", "–" if r is None else _fmt(r, ci)]
        lines.append("| " + " | ".join(cells) + " |")
    note = (
        "\n(own ROM): the ROM columns are the cost on the ROM the learner was trained on (its dataset's "
        "`rom.json`, `analysis.report --own-rom`), not on Table III's ROM plant.\n"
        if any(_rom_reference(res, n) == "own ROM" for n in names)
        else ""
    )
    return "\n".join(lines) + "\n" + note


def _mpc_on_another_rom(ep: dict, name: str, mpc: str, learner_of) -> str:
    """``"DR c (±x % against <mpc> on the shipped ROM, c0), <learner> / <name> = r×; non-DR …"``:
    an MPC row planning with another ROM against the same MPC on the shipped ROM, and the learner
    ``learner_of(day type)`` (a row name or None) over it."""
    same, parts = ep.get(mpc), []
    for key, label in DAY_TYPES:
        c = ep[name][key]
        txt = f"{label} {c:.2f}"
        if same:
            txt += f" ({100 * (c / same[key] - 1):+.1f} % against {mpc} on the shipped ROM, {same[key]:.2f})"
        learner = learner_of(key)
        if learner in ep:
            txt += f", {learner} / {name} = {ep[learner][key] / c:.3f}×"
        parts.append(txt)
    return "; ".join(parts)


def refit_mpc_sentences(res: dict) -> list[str]:
    """For each MPC evaluated with a re-identified ROM (``MPC-ROM (refit k)``): its EnergyPlus cost
    against the same MPC on the shipped ROM, and the round's learner ``ES→DPC (refit k)`` over it
    (the comparison at equal model knowledge)."""
    ep, out = res.get("energyplus", {}), []
    for name in order_controllers(n for n in ep if REFIT_MPC.match(n)):
        m = REFIT_MPC.match(name)
        txt = _mpc_on_another_rom(ep, name, m["mpc"], lambda _, k=m["k"]: f"ES→DPC (refit {k})")
        out.append(f"- {name} (the MPC on round {m['k']}'s re-identified ROM), EnergyPlus: {txt}.")
    return out


def structure_mpc_sentences(res: dict, learners: tuple[str, ...]) -> list[str]:
    """For each MPC-ROM / MPC-ROM-OF planning with a least-squares ROM (``MPC-ROM (ls)``,
    ``MPC-ROM (ls n_a,n_b)``, ``MPC-ROM-OF (ls n_a,n_b)``): its EnergyPlus cost against the same MPC
    on the shipped ROM and the best learner over it; then the ROM criterion of the plant goals (the
    shipped ROM at least as good for MPC on the plant as the first-order least-squares ROM), judged
    on these test days."""
    ep, out = res.get("energyplus", {}), []
    nominal = ep.get("MPC-ROM")
    present = [n for n in learners if n in ep]

    def best(key: str) -> str | None:
        return min(present, key=lambda n: ep[n][key]) if present else None

    for name in order_controllers(n for n in ep if STRUCTURE_MPC.match(n)):
        m = STRUCTURE_MPC.match(name)
        what = "first-order" if m["na"] is None else f"n_a = {m['na']}, n_b = {m['nb']}"
        txt = _mpc_on_another_rom(ep, name, m["mpc"], best)
        out.append(f"- {name} ({m['mpc']} planning with the {what} least-squares ROM), EnergyPlus: {txt}.")
    ls = ep.get("MPC-ROM (ls)")
    if nominal and ls:
        worse = [label for key, label in DAY_TYPES if nominal[key] > ls[key]]
        verdict = "met" if not worse else "not met on " + " and ".join(worse) + " days"
        nums = "; ".join(f"{label} {nominal[key]:.2f} vs {ls[key]:.2f}" for key, label in DAY_TYPES)
        out.append(
            "- ROM criterion (MPC-ROM on the shipped ROM at least as good on the plant as MPC-ROM on the first-order "
            f"least-squares ROM): **{verdict}** ({nums})."
        )
    return out


def refit_rounds(res: dict) -> dict[int, str]:
    """``{round: row}``: 0 = ``ES→DPC``, k = ``ES→DPC (refit k)`` (rows on EnergyPlus)."""
    ep = res.get("energyplus", {})
    rounds = {int(m["k"]): n for n in ep if (m := ROUND.match(n))}
    return {0: "ES→DPC", **dict(sorted(rounds.items()))} if rounds and "ES→DPC" in ep else {}


def plot_rounds(res: dict, path: Path) -> dict[str, Any]:
    """Fig.: EnergyPlus cost by re-identification round (DR and non-DR, seed intervals as error
    bars), with MPC-ROM and MPC-ROM-OF as lines. Returns the figure record of the report."""
    rounds = refit_rounds(res)
    if not rounds:
        return {"skipped": "no re-identified rounds (`ES→DPC (refit k)` rows) on EnergyPlus"}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = res["energyplus"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    ks = list(rounds)
    for ax, (key, label) in zip(axes, DAY_TYPES):
        y = [ep[rounds[k]][key] for k in ks]
        cis = [interval(res, "energyplus", rounds[k], key) for k in ks]
        err = [[v - (c[0] if c else v) for v, c in zip(y, cis)], [(c[1] if c else v) - v for v, c in zip(y, cis)]]
        ax.errorbar(ks, y, yerr=err, marker="o", capsize=4, color="tab:purple", label="ES→DPC, round k")
        for ref, style in (("MPC-ROM", "--"), ("MPC-ROM-OF", ":")):
            if ref in ep:
                ax.axhline(ep[ref][key], ls=style, color="black", lw=1, label=ref)
        ax.set(title=f"{label} test days, EnergyPlus", xlabel="re-identification round", xticks=ks)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean daily cost")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"path": str(path), "rounds": {k: rounds[k] for k in ks}}


__all__ = [
    "PLANT_GOALS",
    "md_rom_to_plant",
    "plant_goal_sentences",
    "plot_rounds",
    "refit_mpc_sentences",
    "structure_mpc_sentences",
    "refit_rounds",
]
