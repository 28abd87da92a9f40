"""analysis.plant: the best learner against the plant goals (interval rule, by how much a goal
is missed), the ROM → EnergyPlus table and the cost by re-identification round."""

import pytest

from analysis.plant import md_rom_to_plant, plant_goal_sentences, plot_rounds, refit_rounds


def results():
    seeded = {
        "seeds": [0, 1, 2],
        "ci95": {"dr": [95.0, 105.0], "non_dr": [75.0, 85.0]},
        "ratio_to_mpc_rom": {"dr": 0.8, "non_dr": 0.8, "ci95": {"dr": [0.76, 0.84], "non_dr": [0.75, 0.85]}},
        "ratio_to_mpc_rom_of": {"dr": 1.0, "non_dr": 0.95, "ci95": {"dr": [0.97, 1.04], "non_dr": [0.90, 0.99]}},
        "ratio_energyplus_to_rom": {"dr": 1.25, "non_dr": 1.05, "ci95": {"dr": [1.2, 1.3], "non_dr": [1.02, 1.08]}},
    }
    return {
        "rom": {
            "ES→DPC": {"dr": 80.0, "non_dr": 76.0, "seeds": [0, 1, 2], "ci95": {"dr": [78, 82], "non_dr": [75, 77]}},
            "ES→DPC (refit 1)": {"dr": 70.0, "non_dr": 70.0},
            "MPC-ROM": {"dr": 90.0, "non_dr": 80.0},
            "MPC-ROM-OF": {"dr": 90.0, "non_dr": 80.0},
        },
        "energyplus": {
            "ES→DPC": {"dr": 100.0, "non_dr": 80.0, **seeded},
            "ES→DPC (refit 1)": {"dr": 120.0, "non_dr": 90.0},  # a single row: its own values
            "MPC-ROM": {"dr": 125.0, "non_dr": 100.0},
            "MPC-ROM-OF": {"dr": 100.0, "non_dr": 84.2},
        },
    }


def test_best_learner_goal_verdicts_follow_the_intervals():
    lines = plant_goal_sentences(results(), ("ES→DPC", "ES→DPC (refit 1)"))
    dr, nodr = lines[:3], lines[3:]
    assert len(nodr) == 3 and all("best learner (ES→DPC)" in s for s in lines)  # lowest EnergyPlus mean, both
    assert "**met: 0.800× [0.760–0.840]**" in dr[0]  # ≤ 0.90× MPC-ROM: the whole interval inside
    assert "**undecided: 1.000× [0.970–1.040]**" in dr[1]  # vs MPC-ROM-OF: straddles 1
    assert "**not met: 1.250× [1.200–1.300]**; +13.6 % against the goal" in dr[2]  # ≤ 1.10× its ROM cost
    assert "**met: 0.950× [0.900–0.990]**" in nodr[1] and "**met: 1.050×" in nodr[2]
    assert plant_goal_sentences({"rom": {}}, ("ES→DPC",))[0].startswith("- **not measured**")


def test_rom_to_plant_table_and_rounds(tmp_path):
    md = md_rom_to_plant(results())
    assert "| ES→DPC | 80.00 | 100.00 | 1.250× [1.200–1.300] | 76.00 | 80.00 | 1.050× [1.020–1.080] |" in md
    assert "| ES→DPC (refit 1) | 70.00 | 120.00 | 1.714× |" in md  # a row without seeds: the plain ratio
    assert refit_rounds(results()) == {0: "ES→DPC", 1: "ES→DPC (refit 1)"}
    rec = plot_rounds(results(), tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 10_000 and rec["rounds"] == {0: "ES→DPC", 1: "ES→DPC (refit 1)"}
    res = results()
    del res["energyplus"]["ES→DPC (refit 1)"]
    assert "skipped" in plot_rounds(res, tmp_path / "none.png") and not (tmp_path / "none.png").exists()


@pytest.mark.parametrize("name", ["MPC-ROM-OF", "MPC-ROM-OF (persistence)", "MPC-ROM (noisy)", "oracle"])
def test_classical_rows_are_not_learners(name):
    from analysis.report import is_classical, learners

    assert is_classical(name) and not is_classical("ES→DPC (ensemble)")
    assert learners({"energyplus": {name: {}, "ES→DPC (ensemble)": {}}}) == ("ES→DPC (ensemble)",)


def test_readme_blocks_plant_and_ray_scaling():
    import json

    from analysis.readme_tables import gen_es_ray_scaling, gen_plant

    block = gen_plant({**results(), "runs": {"evaluate": "e1"}})
    assert "| ES→DPC | 80.00 |" in block and "best learner (ES→DPC) ≤ 0.90× MPC-ROM" in block and "`e1`" in block
    bench = {
        "max_actors": 2,
        "population_where_actors_pay": 683,
        "loadavg_start": [0.4, 0.5, 0.6],
        "cpu_count": 2,
        "rows": [
            {
                "population": 128,
                "episodes_per_member": 2,
                "local_s": 0.5,
                "ray1_s": 0.6,
                "ray2_s": 0.55,
                "efficiency_per_actor": {"1": 1.0, "2": 0.545},
            },
            {
                "population": 683,
                "episodes_per_member": 1,
                "local_s": 2.0,
                "ray1_s": 2.1,
                "ray2_s": 1.2,
                "efficiency_per_actor": {"1": 1.0, "2": 0.875},
            },
        ],
    }
    md = gen_es_ray_scaling(json.loads(json.dumps(bench)))
    assert "| 128 × 2 | 0.50 | 0.60 | 0.55 | 0.55 |" in md and "| 683 × 1 | 2.00 | 2.10 | 1.20 | 0.88 |" in md
    assert "from population 683 on" in md and "load average at start 0.4 on 2 cores" in md


def test_env_block_shows_the_ensemble_column_when_measured():
    from analysis.readme_tables import gen_env_throughput

    row = {"B": 64, "lean_sps": 1000.0, "lean_sps_cpu_time": 1000.0, "stored_sps": 500.0}
    d = {"results": [row], "targets": {"lean_sps_target": 10, "lean_target_met": True, "ratio_target": 100}}
    assert "ensemble" not in gen_env_throughput(d).split("\n")[0]
    d["results"] = [{**row, "lean_ens_sps": 900.0, "ens_over_single_cpu_time": 0.9}]
    d["targets"] |= {"ensemble_members": 16, "ens_ratio_target": 0.8, "ens_target_met": True}
    md = gen_env_throughput(d)
    assert "lean, 16-ROM ensemble" in md and "| 64 | 1,000 | 1,000 | 900 | 0.90× | 500 |" in md
    assert "16-member ROM ensemble ≥ 0.8× the single-ROM throughput at the largest B (CPU time) — **met**" in md


def test_refit_mpc_sentences_compare_at_equal_model_knowledge():
    from analysis.plant import refit_mpc_sentences

    ep = {
        "MPC-ROM": {"dr": 130.0, "non_dr": 160.0},
        "MPC-ROM (refit 1)": {"dr": 117.0, "non_dr": 120.0},
        "ES→DPC (refit 1)": {"dr": 105.3, "non_dr": 126.0},
    }
    (line,) = refit_mpc_sentences({"energyplus": ep})
    assert line.startswith("- MPC-ROM (refit 1) (the MPC on round 1's re-identified ROM), EnergyPlus: DR 117.00")
    assert "(-10.0 % against MPC-ROM on the shipped ROM, 130.00)" in line and "= 0.900×" in line  # 105.3 / 117
    assert "(-25.0 % against MPC-ROM on the shipped ROM, 160.00)" in line and "= 1.050×" in line  # 126 / 120
    assert refit_mpc_sentences({"energyplus": {"MPC-ROM": ep["MPC-ROM"]}}) == []


def test_structure_mpc_rows_and_the_rom_criterion_come_from_the_numbers():
    from analysis.plant import structure_mpc_sentences

    res = results()
    assert structure_mpc_sentences(res, ("ES→DPC",)) == []  # no such rows: nothing said
    res["energyplus"]["MPC-ROM (ls)"] = {"dr": 110.0, "non_dr": 105.0}
    res["energyplus"]["MPC-ROM (ls 3,3)"] = {"dr": 100.0, "non_dr": 90.0}
    lines = structure_mpc_sentences(res, ("ES→DPC", "ES→DPC (refit 1)"))
    assert len(lines) == 3
    ls = next(s for s in lines if s.startswith("- MPC-ROM (ls) "))
    assert "first-order least-squares ROM" in ls and "DR 110.00 (-12.0 % against MPC-ROM on the shipped ROM" in ls
    o33 = next(s for s in lines if s.startswith("- MPC-ROM (ls 3,3)"))
    assert "n_a = 3, n_b = 3" in o33 and "ES→DPC / MPC-ROM (ls 3,3) = 1.000×" in o33  # DR: 100 / 100
    # shipped MPC-ROM 125 > 110 on DR days, 100 <= 105 on non-DR days
    assert lines[-1].startswith("- ROM criterion") and "**not met on DR days**" in lines[-1]
    res["energyplus"]["MPC-ROM"] = {"dr": 105.0, "non_dr": 100.0}
    assert "**met**" in structure_mpc_sentences(res, ("ES→DPC",))[-1]


def test_rom_orders_verdict_and_table():
    from analysis.rom_orders import md_table, parse_orders, rom_file_name, verdict

    rows = {
        "shipped (oe)": {"n_a": 1, "n_b": 1, "meets_target": True, "mean_cost": 180.0},
        "ls": {"n_a": 1, "n_b": 1, "meets_target": False, "mean_cost": 160.0},
        "ls 2,2": {"n_a": 2, "n_b": 2, "meets_target": True, "mean_cost": float("nan")},  # its plant runs failed
    }
    assert "`shipped (oe)` controls the plant best" in verdict(rows, 0.5) and "worse than" in verdict(rows, 0.5)
    rows["ls 3,3"] = {"n_a": 3, "n_b": 3, "meets_target": True, "mean_cost": 136.0}
    v = verdict(rows, 0.5)
    assert "`ls 3,3`" in v and "-15.0 %" in v and "at least as good as" in v
    for r in rows.values():
        r |= {"free_run_24h_rmse_K": [0.4] * 5, "cases": {"a": r["mean_cost"]}, "mpc_fallbacks": 0}
    table = md_table({"rows": rows, "selection": {"cases": ["a"]}, "reference": "ls", "target_K": 0.5})
    assert "| `ls 3,3` | 3, 3 |" in table and "| 136.00 | 0.850× |" in table and "| — | — | nan |" not in table
    assert parse_orders(["2,2", "3, 1"]) == [(2, 2), (3, 1)] and rom_file_name("ls 3,3") == "ls-3-3.json"
    with pytest.raises(SystemExit, match="not 1,1"):
        parse_orders(["1,1"])


def test_rom_orders_fits_an_order_the_shipped_rom_is_not_twice():
    from analysis.rom_orders import candidates
    from torchrl_bldg.data.dataset import BuildingDataset, load_rom
    from torchrl_bldg.generation.identify import HIGHER_ORDER_METHODS, method_order

    ds = BuildingDataset.default()
    method = load_rom(ds.folder).metrics["method"]
    if method not in HIGHER_ORDER_METHODS:
        pytest.skip(f"the shipped ROM is {method}, not a higher-order least-squares fit")
    na, nb = method_order(method)
    cands = candidates(ds, [(na, nb)])
    assert set(cands) == {f"shipped ({method})", "ls"}  # the shipped row is the (na, nb) LS fit
    assert (cands[f"shipped ({method})"].n_a, cands["ls"].n_a) == (na, 1)
