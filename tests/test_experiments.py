"""A small simulation experiment: repair must lift the test overlap over the initial holes."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import pytest

from sortsketch import experiments
from sortsketch.cli import main


def test_a_small_experiment_raises_the_overlap_over_iterations():
    config = experiments.Config(("neck",), runs=2, iterations=2, test_traces=4, seed=3)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = experiments.run_experiment(config, pool, progress=False)
    neck = results["tasks"]["neck"]
    for algo in experiments.ALGORITHMS:
        assert len(neck[algo]["overlap_mean"]) == 2
        assert neck[algo]["overlap_mean"][-1] > neck["initial_overlap"] + 0.3
        assert all(s > 0 for s in neck[algo]["seconds_mean"])


def test_the_quick_experiment_writes_results_table_and_plots(tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["experiment", "simulation", "--quick", "--tasks", "neck", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["runs"] == experiments.quick_config(["neck"]).runs
    neck = results["tasks"]["neck"]
    assert set(neck) >= {"search", "bayes", "bayes_noisy", "initial_overlap"}
    assert neck["bayes"]["overlap_mean"][-1] > neck["initial_overlap"]
    for name in ("overlap", "time", "noise"):
        assert (out / f"fig5_{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| neck | bayes |" in capsys.readouterr().out


def test_an_unknown_task_is_a_usage_error(capsys):
    assert main(["experiment", "simulation", "--tasks", "chess", "--quick"]) == 2
    assert "unknown task 'chess'" in capsys.readouterr().err


def test_adaptation_cuts_the_taps_after_a_repair_in_each_environment():
    rows = experiments.adaptation(iterations=4, noisy_from=2, seed=0)
    assert [r["room"] for r in rows] == ["quiet", "quiet", "noisy", "noisy"]
    first, second, third, fourth = rows
    assert first["taps"] > second["taps"]
    assert third["taps"] > fourth["taps"]
    for r in (first, third):
        assert r["overlap_after"] > r["overlap_before"]
        assert r["truth_after"] > r["truth_before"]


def test_the_experiment_runs_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "exp"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        argv = [
            "experiment",
            "simulation",
            "--tasks",
            "neck",
            "--runs",
            "2",
            "--iterations",
            "2",
            "--test-traces",
            "2",
            "--out",
            str(out),
            "--dask",
            cluster.scheduler_address,
        ]
        assert main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert len(results["tasks"]["neck"]["bayes"]["overlap_mean"]) == 2


def test_an_unreachable_dask_scheduler_is_a_usage_error(capsys):
    pytest.importorskip("distributed")
    argv = ["experiment", "simulation", "--quick", "--dask", "tcp://127.0.0.1:9"]
    assert main(argv) == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in capsys.readouterr().err


def test_the_adaptation_table_puts_the_papers_table_i_beside_ours():
    rows = [
        {"iteration": i + 1, "room": "quiet" if i < 3 else "noisy", "taps": 1,
         "overlap_before": 0.5, "overlap_after": 0.9}
        for i in range(7)
    ]
    lines = experiments.adaptation_paper_table(rows).splitlines()
    assert lines[0] == (
        "| iteration | room | overlap before [paper] | overlap after [paper] | taps [paper] |"
    )
    assert lines[2] == "| 1 | quiet | 0.5000 [0.3312] | 0.9000 [0.9456] | 1 [5] |"
    assert lines[5] == "| 4 | noisy | 0.5000 [0.1790] | 0.9000 [0.9997] | 1 [5] |"
    assert lines[7] == "| 6 | noisy | 0.5000 [0.7542] | 0.9000 [0.9993] | 1 [2] |"
    assert lines[8] == "| 7 | noisy | 0.5000 | 0.9000 | 1 |"  # past the paper's six


def test_experiment_adaptation_writes_the_paper_columns_and_table1_png(tmp_path, capsys):
    out = tmp_path / "adapt"
    assert main(["experiment", "adaptation", "--runs", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| 1 | quiet |" in printed and "[0.3312]" in printed and "[0.1790]" in printed
    assert "[0.3312]" in (out / "results.md").read_text()
    results = json.loads((out / "results.json").read_text())
    assert [r["room"] for r in results["rows"]] == ["quiet"] * 3 + ["noisy"] * 3
    assert results["config"] == {"iterations": 6, "noisy_from": 3, "seed": 0,
                                 "window_ms": 2000.0, "forget": 0.5, "runs": 1,
                                 "people_model": "plain"}
    assert list(results["forgetting"]) == ["no forgetting", "forget λ=0.5"]
    assert (out / "table1.png").read_bytes()[:8] == PNG


# Fig. 6 ---------------------------------------------------------------------------


def test_a_person_drawn_from_a_scenario_has_their_own_delays_and_levels_inside_its_ranges():
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario

    base = bundled_scenario("neck", sketch_for("neck"))
    a = experiments.person_scenario(base, np.random.default_rng(1))
    b = experiments.person_scenario(base, np.random.default_rng(2))
    assert a.reaction.low == a.reaction.high
    assert base.reaction.low <= a.reaction.low <= base.reaction.high
    assert a.reaction != b.reaction
    wide = base.intentions["left"].inputs["headTiltAngle"]
    own = a.intentions["left"].inputs["headTiltAngle"]
    assert wide.a <= own.a < own.b <= wide.b
    assert own.b - own.a == pytest.approx((wide.b - wide.a) / 2)


def test_users_results_have_a_mean_and_sd_per_iteration_and_are_deterministic_for_a_seed():
    config = experiments.UsersConfig(("neck", "qa"), people=2, iterations=3, seed=5)
    with ThreadPoolExecutor(max_workers=2) as pool:
        first = experiments.run_users(config, pool, progress=False)
        again = experiments.run_users(config, pool, progress=False)
    other = experiments.run_users(
        experiments.UsersConfig(("neck",), people=2, iterations=3, seed=6),
        ThreadPoolExecutor(max_workers=2), progress=False,
    )
    def timeless(results):  # repair seconds are the one measurement a seed does not fix
        people = {t: [[{k: v for k, v in it.items() if k != "seconds"} for it in person]
                      for person in per["people"]] for t, per in results["tasks"].items()}
        return json.dumps(results["config"]), people

    assert timeless(first) == timeless(again)
    assert first["tasks"]["neck"]["taps"] == again["tasks"]["neck"]["taps"]
    assert first["tasks"]["neck"]["people"] != other["tasks"]["neck"]["people"]
    for task in ("neck", "qa"):
        per = first["tasks"][task]
        assert len(per["people"]) == 2
        for measure in ("overlap_before", "overlap_after", "taps"):
            assert len(per[measure]["mean"]) == len(per[measure]["sd"]) == 3
        # the initial holes never move on their own: every first interaction needs taps
        assert per["taps"]["mean"][0] > 0
        assert per["overlap_after"]["mean"][0] > per["overlap_before"]["mean"][0]


def test_the_users_table_has_the_papers_first_and_last_iterations_in_brackets():
    config = experiments.UsersConfig(("neck", "qa"), people=1, iterations=4, seed=0)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = experiments.run_users(config, pool, progress=False)
    lines = experiments.users_table(results).splitlines()
    assert lines[0] == "| task | measure | iter 1 | iter 2 | iter 3 | iter 4 |"
    rows = {tuple(c.strip() for c in line.split("|")[1:3]): line for line in lines[2:8]}
    assert set(rows) == {(t, m) for t in ("neck", "qa")
                         for m in ("overlap before", "overlap after", "taps")}
    before = rows[("neck", "overlap before")].split("|")[3:7]
    assert "[0.33 ± 0.08]" in before[0] and "[0.80 ± 0.30]" in before[3]
    assert "[" not in before[1] and "[" not in before[2]  # not in the paper's text
    taps = rows[("qa", "taps")].split("|")[3:7]
    assert "[5.00]" in taps[0] and "[2.88 ± 2.88]" in taps[3]
    assert "[" not in rows[("qa", "overlap after")]
    assert "subjective ratings" in lines[-1]


def test_experiment_users_quick_writes_results_table_and_figure(tmp_path, capsys):
    out = tmp_path / "users"
    assert main(["experiment", "users", "--quick", "--seed", "3", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["people"] == experiments.quick_users(["neck"]).people
    assert results["config"]["seed"] == 3
    assert set(results["tasks"]) == {"neck", "qa"}
    assert "| neck | taps |" in (out / "results.md").read_text()
    assert (out / "fig6.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| qa | overlap before |" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["experiment", "users", "--tasks", "storytelling", "--quick"],
         "sortsketch: error: unknown task 'storytelling' for experiment users (tasks: neck, qa)"),
        (["experiment", "users", "--people", "0"], None),
        (["experiment", "crowd"], None),
    ],
)
def test_bad_users_flags_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err
    if message is not None:
        assert err == message
    assert not (tmp_path / "o").exists()


def test_experiment_users_runs_on_a_dask_cluster_and_matches_the_local_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    argv = ["experiment", "users", "--tasks", "neck", "--people", "2", "--iterations", "2"]
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        assert main([*argv, "--out", str(tmp_path / "d"), "--dask", cluster.scheduler_address]) == 0
    assert main([*argv, "--out", str(tmp_path / "l")]) == 0
    on_dask = json.loads((tmp_path / "d" / "results.json").read_text())["tasks"]["neck"]
    local = json.loads((tmp_path / "l" / "results.json").read_text())["tasks"]["neck"]
    assert on_dask["taps"] == local["taps"]
    assert on_dask["overlap_before"] == local["overlap_before"]
