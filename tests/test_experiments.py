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
