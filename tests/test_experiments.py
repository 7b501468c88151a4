"""The experiments: each one's shape (results.json, results.md, PNGs; deterministic for a
seed; the same on Dask), ``experiment all``, and what each experiment must show."""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from sortsketch.cli import main
from sortsketch.cli.experiment import EXPERIMENTS, experiment_module
from sortsketch.experiments import common, simulation, users
from sortsketch.experiments.adaptation import adaptation, adaptation_paper_table

PNG = b"\x89PNG\r\n\x1a\n"


def _quick(name: str, seed: int = 0) -> object:
    module = experiment_module(name)
    return module.quick(module.Config(seed=seed))


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_every_experiment_has_the_one_shape(name: str) -> None:
    module = experiment_module(name)
    assert module.Config().seed == 0  # ``experiment all`` sets every experiment's seed
    assert module.quick(module.Config(seed=3)).seed == 3
    assert module.__doc__ and module.Config.__doc__


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_every_experiment_writes_its_files_is_deterministic_and_the_same_on_dask(
    name, tmp_path, capsys
):
    """``--quick``: results.json (read back), results.md (what is printed), one PNG per
    figure and nothing else; on a Dask cluster, the same results apart from the timings."""
    distributed = pytest.importorskip("distributed")
    argv = ["experiment", name, "--quick", "--seed", "2"]
    assert main([*argv, "--out", str(tmp_path / "l")]) == 0
    printed = capsys.readouterr().out
    local = json.loads((tmp_path / "l" / "results.json").read_text())
    assert local["experiment"] == name
    assert local["config"] == common.config_json(_quick(name, seed=2))
    markdown = (tmp_path / "l" / "results.md").read_text()
    assert markdown.startswith("| ") and markdown in printed
    stems = list(experiment_module(name).figures(local))
    common.pyplot().close("all")
    assert {p.name for p in (tmp_path / "l").iterdir()} == {
        "results.json", "results.md", *(f"{stem}.png" for stem in stems)}
    assert all(p.read_bytes()[:8] == PNG for p in (tmp_path / "l").glob("*.png"))
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        assert main([*argv, "--out", str(tmp_path / "d"), "--dask", cluster.scheduler_address]) == 0
    on_dask = json.loads((tmp_path / "d" / "results.json").read_text())
    assert common.timeless(on_dask) == common.timeless(local)


def test_another_seed_gives_other_results() -> None:
    config = users.quick(users.Config(("neck",), seed=1))
    with ThreadPoolExecutor(max_workers=2) as pool:
        first = users.run(config, pool)
        other = users.run(users.Config(("neck",), people=2, iterations=2, seed=2), pool)
    assert first["tasks"]["neck"]["people"] != other["tasks"]["neck"]["people"]


def test_jobs_come_back_in_the_order_they_were_given_whatever_order_they_end_in() -> None:
    import threading
    from functools import partial

    release = threading.Event()

    def job(i: int) -> int:
        if i == 0:
            release.wait(5)  # the first ends last
        else:
            release.set()
        return i

    with ThreadPoolExecutor(max_workers=2) as pool:
        assert common.run_jobs([partial(job, i) for i in range(2)], pool) == [0, 1]


def test_experiment_all_runs_every_experiment_and_reports_each_ones_wall_time(tmp_path, capsys):
    out = tmp_path / "all"
    assert main(["experiment", "all", "--quick", "--only", "adaptation", "users",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "results.json").read_text())
    assert list(summary["seconds"]) == ["adaptation", "users"]
    assert all(s > 0 for s in summary["seconds"].values())
    assert summary["seconds_total"] == pytest.approx(sum(summary["seconds"].values()))
    assert list(summary["cpu_seconds"]) == ["adaptation", "users"]
    assert all(s > 0 for s in summary["cpu_seconds"].values())
    for name in ("adaptation", "users"):
        assert json.loads((out / name / "results.json").read_text())["experiment"] == name
    printed = capsys.readouterr().out
    assert "| adaptation |" in printed and "| all |" in printed
    assert not (out / "simulation").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["experiment", "users", "--tasks", "storytelling", "--quick"],
         "sortsketch: error: unknown task 'storytelling' for experiment users (tasks: neck, qa)"),
        (["experiment", "simulation", "--tasks", "chess", "--quick"],
         "sortsketch: error: unknown task 'chess' for experiment simulation "
         "(tasks: storytelling, neck, qa)"),
        (["experiment", "users", "--people", "0"], None),
        (["experiment", "simulation", "--sensors", "perfect"], None),
        (["experiment", "adaptation", "--noisy-from", "7"],
         "sortsketch: error: experiment adaptation: noisy_from 7 is past the last of 6 "
         "iterations"),
        (["experiment", "adaptation", "--window-ms", "nan"], None),
        (["experiment", "crowd"], None),
        (["experiment", "all", "--only", "crowd"], None),
        (["experiment", "users", "--dask", "tcp://127.0.0.1:9", "--quick"],
         "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
    ],
)
def test_bad_experiment_flags_are_one_line_and_exit_2(argv, message, capsys, tmp_path):
    if "--dask" in argv:
        pytest.importorskip("distributed")
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err
    if message is not None and "Dask" in message:
        assert err.startswith(f"sortsketch: error: {message}: ")
    elif message is not None:
        assert err == message
    assert not (tmp_path / "o").exists()


def test_an_out_that_is_a_file_is_a_usage_error(tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("x")
    assert main(["experiment", "adaptation", "--out", str(out)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


# Fig. 5 ---------------------------------------------------------------------------


def test_a_small_simulation_raises_the_overlap_over_iterations():
    config = simulation.Config(("neck",), runs=2, iterations=2, test_traces=4, seed=3)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = simulation.run(config, pool)
    neck = results["tasks"]["neck"]
    for algo in simulation.ALGORITHMS:
        assert len(neck[algo]["overlap_mean"]) == 2
        assert neck[algo]["overlap_mean"][-1] > neck["initial_overlap"] + 0.3
        assert all(s > 0 for s in neck[algo]["seconds_mean"])


# Table I --------------------------------------------------------------------------


def test_adaptation_cuts_the_taps_after_a_repair_in_each_environment():
    rows = adaptation(iterations=4, noisy_from=2, seed=0)
    assert [r["room"] for r in rows] == ["quiet", "quiet", "noisy", "noisy"]
    first, second, third, fourth = rows
    assert first["taps"] > second["taps"]
    assert third["taps"] > fourth["taps"]
    for r in (first, third):
        assert r["overlap_after"] > r["overlap_before"]
        assert r["truth_after"] > r["truth_before"]


def test_adaptation_weighs_the_evidence_for_a_change_before_each_update():
    rows = adaptation(iterations=3, noisy_from=3, seed=0)
    # the first update starts from the prior itself: no evidence either way
    assert rows[0]["change_log_bf"] == 0.0
    # in a room that stays quiet, the posterior explains the next trace better than the prior
    assert rows[1]["change_log_bf"] < 0 and rows[2]["change_log_bf"] < 0
    assert all(0 <= r["wish_before"] <= 1 for r in rows)
    # repaired after the first interaction, the robot the person meets next does better
    assert rows[1]["wish_before"] > rows[0]["wish_before"]


def test_recovery_counts_the_loud_interactions_until_the_level_is_reached():
    from sortsketch.experiments.adaptation import interactions_to_recover

    def chain(*before: float) -> list[dict]:
        return [{"room": "quiet", "overlap_before": 1.0}] + [
            {"room": "noisy", "overlap_before": b} for b in before]

    assert interactions_to_recover(chain(0.1, 0.6, 0.8), "overlap_before", 0.75) == 3
    assert interactions_to_recover(chain(0.1, 0.75, 0.2), "overlap_before", 0.75) == 2
    assert interactions_to_recover(chain(0.1, 0.6, 0.7), "overlap_before", 0.75) is None
    # the paper's Table I: 0.179, 0.577, 0.754 after the change
    paper = [{"room": "noisy", "overlap_before": v} for v in (0.179, 0.577, 0.754)]
    assert interactions_to_recover(paper, "overlap_before", 0.75) == 3


def test_the_adaptation_table_puts_the_papers_table_i_beside_ours():
    rows = [
        {"iteration": i + 1, "room": "quiet" if i < 3 else "noisy", "taps": 1,
         "overlap_before": 0.5, "overlap_after": 0.9}
        for i in range(7)
    ]
    lines = adaptation_paper_table(rows).splitlines()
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
                                 "people_model": "plain", "recovered_at": 0.75,
                                 "decision": "map"}
    assert list(results["forgetting"]) == ["no forgetting", "forget λ=0.5"]
    printed_recovery = "| loud interactions until overlap before ≥ 0.75 | 3 |"
    assert printed_recovery in printed
    assert (out / "table1.png").read_bytes()[:8] == PNG


# Fig. 6 ---------------------------------------------------------------------------


def test_a_person_drawn_from_a_scenario_has_their_own_delays_and_levels_inside_its_ranges():
    from sortsketch.simulation.humans import sketch_for
    from sortsketch.simulation.scenario import bundled_scenario

    base = bundled_scenario("neck", sketch_for("neck"))
    a = users.person_scenario(base, np.random.default_rng(1))
    b = users.person_scenario(base, np.random.default_rng(2))
    assert a.reaction.low == a.reaction.high
    assert base.reaction.low <= a.reaction.low <= base.reaction.high
    assert a.reaction != b.reaction
    wide = base.intentions["left"].inputs["headTiltAngle"]
    own = a.intentions["left"].inputs["headTiltAngle"]
    assert wide.a <= own.a < own.b <= wide.b
    assert own.b - own.a == pytest.approx((wide.b - wide.a) / 2)


def test_users_results_have_a_mean_and_sd_per_iteration():
    config = users.Config(("neck", "qa"), people=2, iterations=3, seed=5)
    with ThreadPoolExecutor(max_workers=2) as pool:
        first = users.run(config, pool)
    for task in ("neck", "qa"):
        per = first["tasks"][task]
        assert len(per["people"]) == 2
        for measure in ("overlap_before", "overlap_after", "taps"):
            assert len(per[measure]["mean"]) == len(per[measure]["sd"]) == 3
        # the initial holes never move on their own: every first interaction needs taps
        assert per["taps"]["mean"][0] > 0
        assert per["overlap_after"]["mean"][0] > per["overlap_before"]["mean"][0]


def test_the_users_table_has_the_papers_first_and_last_iterations_in_brackets():
    config = users.Config(("neck", "qa"), people=1, iterations=4, seed=0)
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = users.run(config, pool)
    lines = users.table(results).splitlines()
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


def test_the_shared_engine_runs_a_trace_once_and_counts_what_each_reuse_saved() -> None:
    from itertools import count

    from sortsketch.language import load
    from sortsketch.simulation.humans import simulate

    program = load("neck")
    ticks = count()
    engine = common.TraceMemoEngine(program, clock=lambda: float(next(ticks)))
    sim = simulate("neck", np.random.default_rng(0))
    first = engine.run(sim.inputs, sim.n_ticks)  # the clock reads 0 and 1: one second
    assert engine.reused_seconds == 0.0
    assert engine.run(sim.inputs, sim.n_ticks) is first
    assert engine.run(sim.inputs, sim.n_ticks) is first
    assert engine.reused_seconds == 2.0
    copy = {k: v.copy() for k, v in sim.inputs.items()}  # known by identity: run again
    assert engine.run(copy, sim.n_ticks) is not first
    assert engine.reused_seconds == 2.0
    assert np.array_equal(engine.run(copy, sim.n_ticks).states, first.states)



@pytest.mark.parametrize("name", ["adaptation", "users", "people", "credit"])
def test_the_closed_loop_experiments_take_a_decision_and_refuse_a_bad_one(name: str) -> None:
    from sortsketch.errors import UsageError

    module = experiment_module(name)
    assert module.Config().decision == "map"  # the paper's, so the README's tables stand
    with pytest.raises(UsageError, match="the decision must be map or expected"):
        module.Config(decision="median")


def test_the_people_experiment_passes_its_decision_to_every_condition(monkeypatch) -> None:
    from sortsketch.experiments import people

    seen = []

    def fake_run(setup, executor=None, progress=False):
        seen.append(setup.decision)
        return {"tasks": {}}

    monkeypatch.setattr(users, "run", fake_run)
    people.run(people.quick(people.Config(decision="expected")))
    assert seen and set(seen) == {"expected"}
