"""tools/generalisation_benchmark.py: every family's draws stay in their stated ranges and are reproducible
from the seed, the scores' windows against a hand-made error trace, the sign test against the binomial
distribution, and a run of the tool at toy size."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

TOOL = Path(__file__).resolve().parents[3] / "tools" / "generalisation_benchmark.py"
spec = importlib.util.spec_from_file_location("generalisation_benchmark", TOOL)
gb = importlib.util.module_from_spec(spec)
spec.loader.exec_module(gb)
DT = 0.02


@pytest.mark.parametrize("family", gb.FAMILIES["quadrotor"])
def test_the_draws_are_in_their_ranges_and_reproducible(family):
    for i in range(20):
        t, f, changes = gb.draw(family, np.random.default_rng([3, i]), DT)
        again = gb.draw(family, np.random.default_rng([3, i]), DT)
        np.testing.assert_array_equal(f, again[1])
        assert t[-1] == pytest.approx(gb.DURATION) and f.shape == (len(t), 3) and np.all(f[:, 2] == 0)
        magnitude = np.linalg.norm(f, axis=1)
        assert magnitude.max() <= {"gusts": 2.5, "turbulent": 5.0}.get(family, 1.5) + 1e-9, family
        assert (family in gb.CONTINUOUS) == (not changes)
        if family in ("step", "step_beyond"):
            (c,) = changes
            assert 2.0 <= c <= 3.5
            before, after = f[t < c - 1e-9, 0], f[t >= c + 1e-9, 0]
            assert np.ptp(before) == 0 and np.ptp(after) == 0
            if family == "step":
                assert abs(after[0] - before[0]) >= 0.5 and abs(after[0]) <= 1
            else:
                assert 1.0 <= abs(after[0]) <= 1.5
        if family == "rotating":
            assert np.ptp(magnitude) < 1e-9 and 0.5 <= magnitude[0] <= 1.5
        if family == "square":
            assert all(f[int(round(c / DT)), 0] != f[int(round(c / DT)) - 1, 0] for c in changes)


def test_the_other_robots_contexts_are_in_their_ranges_and_parse():
    from wpcanode import get_robot

    sphero, push = (get_robot(r).load_scene() for r in ("sphero", "push"))
    from wpcanode.robots.push.conditions import parse_condition
    from wpcanode.robots.sphero.floors import parse_floor

    for i in range(30):
        for family in gb.FAMILIES["sphero"]:
            floor = parse_floor(gb.context_spec("sphero", family, np.random.default_rng([5, i]), sphero), sphero)
            (f,) = floor.floors
            mus = [f.base] if family == "uniform_beyond" else [p[4] for p in f.patches]
            inside = [0.2 <= m <= 1.0 for m in mus]
            assert all(inside) if family == "patches" else not any(inside), (family, mus)
            assert family == "uniform_beyond" or (2 <= len(f.patches) <= 4 and f.base == sphero.floor.cloth)
        for family in gb.FAMILIES["push"]:
            c = parse_condition(gb.context_spec("push", family, np.random.default_rng([5, i]), push), push).config
            if family == "offset_beyond":
                assert -6 <= c.com[0] <= -1 or 4.5 <= c.com[0] <= 6
            elif family == "across":  # along the axis in the training range, across it 1-2.5 cm either way
                assert 0 <= c.com[0] <= 3.6 and 1 <= abs(c.across) <= 2.5 and c.switch_step < 0
            else:
                assert (
                    5 <= c.switch_step <= 15 and abs(c.after[0] - c.com[0]) >= 2 and max(map(abs, c.offsets_cm())) <= 5
                )


def test_the_scores_windows():
    err = np.full(251, 0.01)
    err[:100] = 1.0  # the approach, not scored
    err[150:200] = 0.1  # the second after a change at 3 s
    after, settled = gb.scores(err, [3.0], DT)
    assert after == pytest.approx(0.1) and settled == pytest.approx(0.01)
    assert math.isnan(gb.scores(err, [], DT)[0])  # no change: no after-change window
    assert math.isnan(gb.scores(err, [1.0], DT)[0])  # a change during the approach is not scored


def test_the_sign_test_is_the_binomial_tail():
    assert gb.sign_test(8, 0) == pytest.approx(2 / 2**8)
    assert gb.sign_test(6, 2) == pytest.approx(2 * (1 + 8 + 28) / 256)
    assert gb.sign_test(4, 4) == 1.0 and gb.sign_test(0, 0) == 1.0


def test_the_context_error_is_the_rms_in_training_standard_deviations():
    """Two components, the second never varied (its std 1, counted at the first's 0.5): a hand-made trace."""

    class Model:
        e_std = torch.tensor([0.5, 1.0])
        e_mean = torch.zeros(2)
        ne = 2

    met = np.zeros((2, 4, 2))
    met[0, 2:, 0] = 1.0  # world 0: 1 (2 std) off in the first component on the last two steps
    met[1, :, 1] = 0.25  # world 1: 0.25 off in the never-varied one on every step (0.5 std)
    scored = np.array([False, True, True, True])
    err = gb.context_error(met, np.zeros((2, 2)), Model(), scored)
    assert err == pytest.approx([math.sqrt((0 + 4 + 4) / 3), 0.5])


def test_the_tool_runs_a_family_for_the_reference_controller(tmp_path):
    subprocess.run([sys.executable, str(TOOL), "--out", str(tmp_path), "--families", "step,rotating", "--rows",
                    "PID"], check=True, cwd=TOOL.parents[1], capture_output=True)  # fmt: skip
    r = json.loads((tmp_path / "benchmark.json").read_text())
    step, rotating = r["families"]["step"]["rows"]["PID"], r["families"]["rotating"]["rows"]["PID"]
    assert len(step["after_change_rms_m"]) == 8 and step["failed"] == 0 and 0 < step["after_change_mean_m"] < 0.2
    assert rotating["after_change_mean_m"] is None and 0 < rotating["settled_mean_m"] < 0.2
    assert (tmp_path / "benchmark.png").stat().st_size > 0 and "| step |" in (tmp_path / "benchmark.md").read_text()
    # a family's episodes depend on the seed and the family, not on which others run beside it (PID repeats itself)
    alone = tmp_path / "alone"
    subprocess.run([sys.executable, str(TOOL), "--out", str(alone), "--families", "rotating", "--rows", "PID"],
                   check=True, cwd=TOOL.parents[1], capture_output=True)  # fmt: skip
    again = json.loads((alone / "benchmark.json").read_text())["families"]["rotating"]["rows"]["PID"]
    assert again["settled_rms_m"] == rotating["settled_rms_m"]
