"""Repair past enumeration (sortsketch.repair.scalable, particles, the pipeline's choice):
coordinate ascent against exhaustive search where both run, the budget, bad input, and
the factored posterior across sessions."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from test_vectorized import events, input_traces, realistic_inputs, regimes, sketches

from sortsketch.cli import main
from sortsketch.engine.interpreter import run_trace
from sortsketch.errors import SketchRuntimeError, SortsketchError
from sortsketch.language import Program, compile_source, load
from sortsketch.language.limits import MAX_GRID_POINTS
from sortsketch.repair import Example, RepairError, joint_prior
from sortsketch.repair.particles import FactorPosterior, load_factored, save_factored
from sortsketch.repair.pipeline import (
    DEFAULT_MAX_GRID,
    choose_algorithm,
    engine_for,
    holes_from_posterior,
    initial_posterior,
    load_prior,
    repair,
)
from sortsketch.repair.posterior import Posterior
from sortsketch.repair.scalable import flat_index, related_blocks

TIE_SCORE = 1e-9


def inputs_for(program: Program, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Realistic inputs for the bundled sketches' signals; tilt-like regimes and sparse
    events for any other (neck-reference's faceAngle, noseAngle, readyTapped...)."""
    known = realistic_inputs(_known(program), rng, n)
    out = {}
    for name, kind in program.inputs.items():
        if name in known:
            out[name] = known[name]
        elif kind == "number":
            out[name] = regimes(rng, n, [-40, -25, -10, 0, 10, 25, 40], 3.0)
        else:
            out[name] = events(rng, n, 0.03)
    return out


def _known(program: Program) -> Program:
    names = {"faceYawAngle", "voiceLevel", "headTiltAngle", "sayFinished", "goBackTapped",
             "nextTapped"}
    return dataclasses.replace(
        program, inputs={k: v for k, v in program.inputs.items() if k in names}
    )


def truth_examples(
    program: Program, rng: np.random.Generator, n_traces: int, n_ticks: int, flip: float
) -> list[Example]:
    """Targets from a random true grid point on realistic inputs, with a fraction
    ``flip`` of ticks set to a random state (so the optimum may be below 1)."""
    truth = {h.name: h.grid[int(rng.integers(len(h.grid)))] for h in program.holes}
    out = []
    for _ in range(n_traces):
        inputs = inputs_for(program, rng, n_ticks)
        target = run_trace(program, inputs, n_ticks, truth).states
        for t in np.flatnonzero(rng.random(n_ticks) < flip):
            target[int(t)] = program.states[int(rng.integers(len(program.states)))]
        out.append(Example(inputs, n_ticks, target))
    return out


def test_auto_enumerates_up_to_the_budget_and_searches_past_it() -> None:
    neck = load("neck")  # 714 points
    assert choose_algorithm(neck) == "exhaustive"
    assert choose_algorithm(neck, max_grid=714) == "exhaustive"
    assert choose_algorithm(neck, max_grid=713) == "coordinate"
    assert choose_algorithm(neck, "coordinate") == "coordinate"
    assert load("qa").grid_size <= DEFAULT_MAX_GRID  # the bundled sketches stay exact


def test_exhaustive_forced_over_the_budget_is_one_line_naming_the_size() -> None:
    with pytest.raises(RepairError) as e:
        choose_algorithm(load("neck"), "exhaustive", max_grid=100)
    assert str(e.value) == (
        "neck: the hole grid has 714 points (17 x 21 x 2), more than the exhaustive budget of "
        f"100 (--max-grid); use --algorithm auto or coordinate, or raise --max-grid (at most "
        f"{MAX_GRID_POINTS})"
    )


def test_the_cli_refuses_forced_exhaustive_over_the_budget_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "t.csv"
    table.write_text("t,headTiltAngle,goBackTapped,nextTapped\n0,0,0,0\n100,30,0,1\n")
    assert main(["repair", "neck", str(table), "--algorithm", "exhaustive",
                 "--max-grid", "100"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "714 points" in err and err.startswith("sortsketch: error: ")


@pytest.mark.parametrize("flag", ["0", "-5", str(MAX_GRID_POINTS + 1), "1e3", "many"])
def test_a_max_grid_out_of_range_is_a_one_line_usage_error(
    flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["repair", "neck", "x.csv", "--max-grid", flag]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--max-grid" in err


def test_the_cli_names_the_algorithm_in_plain_and_json_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    program = load("neck")
    rng = np.random.default_rng(3)
    (ex,) = truth_examples(program, rng, 1, 120, 0.0)
    table = tmp_path / "t.csv"
    rows = ["t,headTiltAngle,goBackTapped,nextTapped"] + [
        f"{100 * t},{float(ex.inputs['headTiltAngle'][t])!r},{int(ex.inputs['goBackTapped'][t])},"
        f"{int(ex.inputs['nextTapped'][t])}" for t in range(ex.n_ticks)
    ]
    table.write_text("\n".join(rows) + "\n")
    target = tmp_path / "target.json"
    target.write_text(json.dumps(list(ex.target)))
    args = ["repair", "neck", str(table), "--target", str(target), "--method", "search"]
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    exact = json.loads(capsys.readouterr().out)
    assert exact["algorithm"] == "exhaustive" and exact["guarantee"].startswith("exact")
    assert main([*args, "--json", "--max-grid", "100"]) == 0
    searched = json.loads(capsys.readouterr().out)
    assert searched["algorithm"] == "coordinate" and "local optimum" in searched["guarantee"]
    assert searched["overlap"] == exact["overlap"]
    assert main([*args, "--max-grid", "100"]) == 0
    assert "algorithm: coordinate: a local optimum" in capsys.readouterr().out


@pytest.mark.parametrize("method", ["search", "bayes"])
def test_coordinate_ascent_reaches_the_exhaustive_optimum_on_the_bundled_sketches(
    method: str,
) -> None:
    rng = np.random.default_rng(20201)
    cases = 0
    exact = 0
    for name in ("neck", "qa", "storytelling", "neck-reference"):
        program = load(name)
        for _ in range(5):
            examples = truth_examples(program, rng, 2, 100, flip=float(rng.choice([0, 0.1])))
            full = repair(program, examples, method=method, algorithm="exhaustive")
            fast = repair(program, examples, method=method, algorithm="coordinate")
            cases += 1
            if full.scores is None:  # nothing to repair: both keep the holes
                assert fast.verdict == "nothing to repair"
                exact += 1
                continue
            assert fast.index is not None
            best = float(full.scores.max())
            reached = float(full.scores[fast.index])
            if method == "search":
                exact += reached >= best - TIE_SCORE
            else:
                exact += reached >= best * (1 - 1e-6)
            # within 0.01 mean overlap of the optimum otherwise
            assert np.mean(fast.overlap_after) >= np.mean(full.overlap_after) - 0.01
    assert exact / cases >= 0.95, f"{exact} of {cases}"


def test_coordinate_ascent_reaches_the_exhaustive_optimum_on_generated_sketches() -> None:
    outcomes: list[bool] = []

    @settings(max_examples=60, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(data=st.data())
    def case(data: st.DataObject) -> None:
        program = compile_source(data.draw(sketches()), "gen.sks")
        inputs, n_ticks = data.draw(input_traces(program))
        states = data.draw(st.lists(st.sampled_from(program.states), min_size=n_ticks,
                                    max_size=n_ticks))
        examples = [Example(inputs, n_ticks, states)]
        try:
            full = repair(program, examples, method="search", algorithm="exhaustive")
        except SketchRuntimeError:
            assume(False)  # a bad list index somewhere on the grid: nothing to compare
            return
        fast = repair(program, examples, method="search", algorithm="coordinate")
        best = max(full.overlap_after)
        got = fast.overlap_after[0]
        assert got >= best - 0.01
        outcomes.append(got >= best - TIE_SCORE)

    case()
    assert len(outcomes) >= 30
    assert sum(outcomes) / len(outcomes) >= 0.95, f"{sum(outcomes)} of {len(outcomes)}"


def test_coordinate_ascent_keeps_the_current_holes_on_a_tie() -> None:
    program = compile_source(
        """program tie;
tick 100;
states "lo", "hi";
input x: number;
hole level ~ uniform(1, 3, step=1) = 3;
hole above ~ bernoulli(0.5) = false;
transition {
  if (above ? x > level : x < level) { return "hi"; }
  return "lo";
}
""", "tie.sks")
    x = np.array([0, 5, 5, 0, 5, 0, 0, 5], dtype=float)
    want = ["hi" if v == 5 else "lo" for v in x]
    ex = Example({"x": x}, len(x), want)
    # every level with above = true gives the target; starting at level 2 keeps level 2
    out = repair(program, [ex], method="search", algorithm="coordinate",
                 current={"level": 2, "above": False})
    assert (out.verdict, out.holes) == ("repaired", {"level": 2, "above": True})
    kept = repair(program, [ex], method="search", algorithm="coordinate",
                  current={"level": 2, "above": True})
    assert kept.verdict == "nothing to repair"


def test_related_blocks_are_the_holes_that_meet_in_one_operator_or_let() -> None:
    program = load("qa")
    names = [h.name for h in program.holes]
    blocks = {tuple(names[i] for i in b) for b in related_blocks(program)}
    # speaking alone; finished = silent && looking && !averted: 28875 points, one block
    assert blocks == {
        ("minVoiceLevel", "voiceWindow"),
        ("minVoiceLevel", "silenceTimeout", "maxEngagedAngle", "engagedWindow",
         "minDisengagedAngle", "disengagedTimeout"),
    }


@pytest.mark.parametrize(("step", "blocks"), [(1, [(0, 1), (0, 2), (1, 2)]), (10, [(0, 1, 2)])])
def test_a_group_too_large_for_one_block_is_split_into_pairs(
    step: int, blocks: list[tuple[int, ...]]
) -> None:
    program = compile_source(
        f"""program big;
tick 100;
states "a", "b";
input x: number;
hole p ~ uniform(0, 100, step={step});
hole q ~ uniform(0, 100, step={step});
hole r ~ uniform(0, 100, step={step});
transition {{ if (x > p + q + r) {{ return "b"; }} return "a"; }}
""", "big.sks")
    # one condition reads all three: 101^3 points is past BLOCK_MAX_POINTS, 11^3 is not
    assert related_blocks(program) == blocks


def test_flat_index_is_exact_past_64_bits() -> None:
    shape = (40,) * 15  # 1.07e24 points
    assert flat_index(shape, [39] * 15) == 40**15 - 1
    assert flat_index((3, 4), (2, 1)) == 9


def test_a_factored_posterior_round_trips_and_is_refused_for_another_sketch(
    tmp_path: Path,
) -> None:
    program = load("qa")
    rng = np.random.default_rng(5)
    examples = truth_examples(program, rng, 1, 150, 0.05)
    out = repair(program, examples, algorithm="coordinate", history={"inputs": ["a"]})
    post = out.posterior
    assert isinstance(post, FactorPosterior)
    path = tmp_path / "qa.posterior.npz"
    save_factored(path, post)
    back = load_prior(program, path)
    assert isinstance(back, FactorPosterior)
    for a, b in zip(back.factors, post.factors, strict=True):
        assert np.array_equal(a, b) and math.isclose(float(a.sum()), 1.0)
    assert np.array_equal(back.particles, post.particles)
    assert holes_from_posterior(program, back) == out.holes
    assert back.history[-1]["algorithm"] == "coordinate"
    other = load("neck")
    with pytest.raises(SortsketchError, match="another version of the sketch"):
        load_prior(other, path)


def test_the_factored_posterior_is_the_next_sessions_prior(tmp_path: Path) -> None:
    program = load("qa")
    rng = np.random.default_rng(8)
    first, second = truth_examples(program, rng, 2, 150, 0.0)
    one = repair(program, [first], algorithm="coordinate", history={"session": 1})
    assert isinstance(one.posterior, FactorPosterior)
    path = tmp_path / "p.npz"
    save_factored(path, one.posterior)
    two = repair(program, [second], algorithm="coordinate", prior=load_prior(program, path),
                 current=one.holes, history={"session": 2})
    assert isinstance(two.posterior, FactorPosterior)
    assert [h.get("session") for h in two.posterior.history] == [1, 2]
    # the marginals the review page shows: one distribution per hole over its grid
    marginals = two.marginals(program)
    assert list(marginals) == [h.name for h in program.holes]
    for h in program.holes:
        probs = marginals[h.name]["probs"]
        assert len(probs) == len(h.grid) and math.isclose(sum(probs), 1.0)


def test_an_enumerable_grid_accepts_a_factored_prior_as_its_product(tmp_path: Path) -> None:
    program = load("neck")
    rng = np.random.default_rng(2)
    (ex,) = truth_examples(program, rng, 1, 150, 0.1)
    searched = repair(program, [ex], algorithm="coordinate")
    assert isinstance(searched.posterior, FactorPosterior)
    exact = repair(program, [ex], prior=searched.posterior)
    assert exact.algorithm == "exhaustive" and exact.posterior is not None
    assert math.isclose(float(exact.posterior.probs.sum()), 1.0)


@pytest.mark.parametrize(
    ("member", "bytes_", "message"),
    [
        ("weights", np.array([0.5, 0.6]), "the particle weights sums to 1.1, not 1"),
        ("factors", np.full(3, 1 / 3), "3 factor values for holes of 40 grid values"),
    ],
)
def test_a_bad_factored_posterior_is_one_clear_line(
    tmp_path: Path, member: str, bytes_: np.ndarray, message: str
) -> None:
    program = load("neck")
    post = FactorPosterior.prior_of(program)
    path = tmp_path / "p.npz"
    save_factored(path, post)
    import io
    import zipfile

    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    buffer = io.BytesIO()
    np.save(buffer, bytes_)
    members[f"{member}.npy"] = buffer.getvalue()
    if member == "weights":
        buffer = io.BytesIO()
        np.save(buffer, np.zeros(6, dtype=np.int64))
        members["particles.npy"] = buffer.getvalue()
    with zipfile.ZipFile(path, "w") as z:
        for n, data in members.items():
            z.writestr(n, data)
    with pytest.raises(SortsketchError) as e:
        load_factored(path)
    assert message in str(e.value) and "\n" not in str(e.value)


def _museum() -> ModuleType:
    """The benchmark's museum-guide sketches (``benchmarks/museum.py``)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "museum.py"
    spec = importlib.util.spec_from_file_location("museum", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_initial_posterior_is_dense_when_enumerated_and_factored_past_that() -> None:
    museum = _museum()
    big = compile_source(museum.museum_source(20), "museum20.sks")
    assert big.grid_size > 10**23
    assert isinstance(initial_posterior(big), FactorPosterior)
    assert isinstance(initial_posterior(load("neck")), Posterior)
    with pytest.raises(RepairError, match="not enumerated"):
        joint_prior(big)  # one clear error, never a MemoryError


def test_a_20_hole_sketch_repairs_from_the_cli_and_carries_its_posterior(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    museum = _museum()
    sketch = tmp_path / "museum20.sks"
    sketch.write_text(museum.museum_source(20))
    program = compile_source(sketch.read_text(), str(sketch))
    truth = program.bind({h.name: museum.TRUTH[h.name] for h in program.holes})
    paths = []
    for seed in range(2):
        inputs = museum.visitor_inputs(np.random.default_rng(seed), 200)
        table = tmp_path / f"visit{seed}.csv"
        names = list(program.inputs)
        rows = [",".join(["t", *names])]
        for t in range(200):
            cells = [repr(float(inputs[n][t])) if program.inputs[n] == "number"
                     else str(int(inputs[n][t])) for n in names]
            rows.append(",".join([str(100 * t), *cells]))
        table.write_text("\n".join(rows).replace("nan", "") + "\n")
        target = tmp_path / f"target{seed}.json"
        target.write_text(json.dumps(run_trace(program, inputs, 200, truth).states))
        paths.append((table, target))
    post = tmp_path / "museum20.posterior.npz"
    capsys.readouterr()
    (table, target), (table2, target2) = paths
    assert main(["repair", str(sketch), str(table), "--target", str(target),
                 "--save-posterior", str(post), "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["algorithm"] == "coordinate" and first["grid_size"] > 10**23
    assert first["overlap"][0] > first["overlap_before"][0]
    assert main(["repair", str(sketch), str(table2), "--target", str(target2),
                 "--prior", str(post), "--save-posterior", str(post), "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["algorithm"] == "coordinate"
    saved = load_prior(program, post)
    assert isinstance(saved, FactorPosterior) and len(saved.history) == 2
    assert main(["apply", str(sketch), "--holes", str(post)]) == 0
    assert "hole nearDistance" in capsys.readouterr().out


def test_the_pipeline_reuses_one_compiled_engine_per_sketch_and_grid() -> None:
    neck = load("neck")
    assert engine_for(neck) is engine_for(load("neck"))
    assert engine_for(neck) is not engine_for(load("qa"))
    assert engine_for(neck).grid.size == 714


def test_a_searched_repair_is_deterministic_and_no_worse_than_its_start() -> None:
    program = load("storytelling")
    rng = np.random.default_rng(11)
    examples = truth_examples(program, rng, 2, 100, flip=0.1)
    one = repair(program, examples, method="search", algorithm="coordinate")
    two = repair(program, examples, method="search", algorithm="coordinate")
    assert (one.holes, one.overlap_after) == (two.holes, two.overlap_after)
    assert sum(one.overlap_after) >= sum(one.overlap_before)
    assert one.evaluations > 0 and one.algorithm == "coordinate"


def test_save_posterior_writes_a_factored_posterior_that_load_prior_reads(
    tmp_path: Path,
) -> None:
    # the session loop and the review page save whatever the pipeline returned
    from sortsketch.repair.posterior import save_posterior

    program = load("qa")
    post = FactorPosterior.prior_of(program)
    path = tmp_path / "qa.posterior.npz"
    save_posterior(path, post)
    back = load_prior(program, path)
    assert isinstance(back, FactorPosterior)
    assert [len(f) for f in back.factors] == [len(h.grid) for h in program.holes]
