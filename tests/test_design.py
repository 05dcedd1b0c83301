"""Probe design (`mjx_dlo.design`): the family, the robot's limits, the robust information,
the search on a synthetic engine, a designed probe as a mode, and the C engine's numbers."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np
import pytest
from conftest import SHORT_PROBE, synthetic_rollout

from mjx_dlo import cli, data, design, identifiability, probes
from mjx_dlo.config import PROBE
from mjx_dlo.controller import MAX_STEP, initial_posture, reach
from mjx_dlo.errors import DataError, InputError

ZERO_Q = np.zeros(7, np.float32)


@pytest.mark.parametrize("number", [1, 2, 3])
def test_the_paper_modes_are_points_of_the_family(number):
    ours = probes.plan(design.paper_design(number).mode(), q0=ZERO_Q)
    theirs = probes.plan(number, q0=ZERO_Q)
    for k in theirs:
        np.testing.assert_array_equal(ours[k], theirs[k])


def test_the_c_engine_reach_matches_the_controllers_solve():
    targets = [probes.start_tcp(probes.rest_vertex(v)) for v in (4, 24)] + [np.array([1.5, 0.0, 0.1])]
    q, ok = reach(np.array(targets))
    assert ok.tolist() == [True, True, False]  # 1.5 m from the base: beyond the Panda's 0.855 m
    np.testing.assert_allclose(q[0], initial_posture(targets[0]), atol=1e-5)


def test_decoded_designs_respect_the_speed_limit_and_the_episode():
    import jax

    config = design.SearchConfig(candidates=40)
    for d in design.sample(jax.random.key(3), config, design.SPACE, PROBE, None):
        m = d.mode()
        assert m.probe.t_lift[0] == PROBE.t_close[1] and m.probe.t_drag[0] >= m.probe.t_lift[1] - 1e-9
        assert m.probe.t_drag[1] <= PROBE.duration - design.SPACE.min_hold + 1e-9
        assert d.grasp_vertex % 2 == 0 and d.grasp_vertex in design.SPACE.vertices(d.pinned)
        actions = probes.plan(m, q0=ZERO_Q)["actions"]
        assert np.abs(actions[:, 1:]).max() <= MAX_STEP
        assert d.heading == 0.0 or not d.pinned
        again = design.SPACE.decode(design.encode(d, design.SPACE), d.pinned, d.grasp_vertex)
        np.testing.assert_allclose(dataclasses.astuple(again), dataclasses.astuple(d), atol=1e-9)


def test_prepare_refuses_what_the_robot_cannot_do():
    ok = design.paper_design(2)
    too_fast = dataclasses.replace(ok, drag=0.3, drag_duration=0.5)  # 1.125 m/s at its peak
    odd = dataclasses.replace(ok, grasp_vertex=23)
    too_late = dataclasses.replace(ok, drag_start=7.0)
    out = design.prepare([ok, too_fast, odd, too_late])
    assert out[0][1] == "" and out[0][0]["actions"].shape == (PROBE.steps, 4)
    assert "per-step limit" in out[1][1] and "vertex 23" in out[2][1] and "too late" in out[3][1]
    assert all(plan is None for plan, _ in out[1:])


class Synthetic:
    """A stand-in engine: a design's trajectory is smooth in phi, with a sensitivity that
    grows with its drag and, with free ends, with |heading|; a lift above 8 cm adds a jump
    between phi 0.5 and 0.52 (a contact artefact), a grasp vertex of 40 or more loses the
    grasp. Counts its episodes."""

    name = "synthetic"

    def __init__(self):
        self.episodes_run = 0
        self.basis = np.sin(np.linspace(0.0, 9.0, PROBE.steps * 75)).reshape(PROBE.steps, 75)

    def gain(self, mode):
        p = mode.probe or PROBE
        return p.drag / 0.15 * (1.0 + (0.0 if mode.pinned else abs(mode.heading)))

    def episodes(self, jobs):
        out = []
        for mode, plan, phi in jobs:
            self.episodes_run += 1
            f = 1e-3 * self.gain(mode) * (phi + 0.3 * phi**2) * self.basis
            if (mode.probe or PROBE).lift > 0.08 and phi > 0.51:
                f = f + 0.05 * self.basis
            fault = "grasp slipped 40.0 mm" if mode.grasp_vertex >= 40 else ""
            out.append((f, fault))
        return out


def test_information_takes_the_smooth_side_of_a_jump():
    eng = Synthetic()
    smooth = design.paper_design(2).mode()
    jumpy = dataclasses.replace(design.paper_design(2), lift=0.09).mode()
    res = design.information(eng, [(smooth, None, (0.5,), 0.02), (jumpy, None, (0.5,), 0.02)], 1e-3)
    assert eng.episodes_run == 6
    exact = identifiability.fisher_information(1e-3 * (1 + 0.6 * 0.5) * eng.basis, 1e-3)
    np.testing.assert_allclose(res[0]["central"][0], exact, rtol=1e-9)
    np.testing.assert_allclose(res[0]["information"][0], exact, rtol=0.05)  # one-sided: O(h)
    # Across the jump the central and forward differences explode; the backward one does not.
    assert res[1]["central"][0] > 100 * exact and res[1]["forward"][0] > 100 * exact
    np.testing.assert_allclose(res[1]["information"][0], res[0]["information"][0], rtol=0.1)


def test_search_on_a_synthetic_engine_finds_a_better_probe_and_resumes(tmp_path):
    eng = Synthetic()
    config = design.SearchConfig(rounds=3, candidates=12, phis=(0.0, 1.0), final_phis=(0.0, 0.5, 1.0), finalists=2)
    out = str(tmp_path / "design")
    result = design.search(out, config, "synthetic", make_engine=lambda: eng)
    state = json.load(open(os.path.join(out, "search.json")))
    assert state["complete"] and len(state["rounds"]) == 3
    refs = {c["reference"]: c for c in state["rounds"][0]["candidates"] if c.get("reference")}
    assert set(refs) == {"1", "2", "3"}
    lost = [c for rnd in state["rounds"] for c in rnd["candidates"] if c.get("design")
            and c["design"]["grasp_vertex"] >= 40 and "information" in c and c["fault"]]
    assert all(c["worst_information"] is None for c in lost)
    chosen = design.Design(**result["design"])
    assert chosen.grasp_vertex < 40 and result["step_check"]["passed"]
    assert result["worst_crb_phi"]["designed"] <= min(result["worst_crb_phi"][m] for m in "123")
    assert result["gain_over_mode1"]["worst_crb_ratio"] >= 1.0
    # Later rounds search around the best: their median beats round 0's.
    def median(rnd):
        return np.median([c["worst_information"] for c in rnd["candidates"] if c.get("design")
                          and c["worst_information"]])
    assert median(state["rounds"][-1]) > median(state["rounds"][0])
    for name in ("design.json", "design.md", "design.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    # Run again: the finished rounds are kept; only the finals are measured again.
    before = eng.episodes_run
    again = design.search(out, config, "synthetic", make_engine=lambda: eng)
    assert again["design"] == result["design"]
    finals = 3 * len(config.final_phis) * (2 * config.finalists + 3)
    assert eng.episodes_run - before == finals
    with pytest.raises(InputError, match="other settings"):
        design.search(out, dataclasses.replace(config, seed=1), "synthetic", make_engine=lambda: eng)

    # The designed probe as a mode: generate stores it with its design, a new design is a new dataset.
    mode = design.load(out)
    assert mode.number == "designed" and mode.probe.steps == PROBE.steps
    gen = data.Generation.of(mode, impl="jax")
    ds_dir = str(tmp_path / "data")
    meta = data.generate(ds_dir, gen, 12, envs=12, quiet=True, rollout=synthetic_rollout(mode))
    assert meta["mode"] == "designed" and meta["identity"]["generation"]["design"] == mode.as_dict()
    other = dataclasses.replace(mode, grasp_vertex=mode.grasp_vertex + 2)
    with pytest.raises(DataError, match="another config"):
        data.generate(ds_dir, data.Generation.of(other, impl="jax"), 12, quiet=True, rollout=synthetic_rollout(other))
    assert "design" not in data.identity(data.Generation(mode=2))["generation"]  # old datasets still match


def test_designed_mode_errors_are_one_line(tmp_path, capsys):
    import train

    assert cli.main(["generate", "--mode", f"designed:{tmp_path}", "--episodes", "2", "--out",
                     str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "design.json" in err
    assert train.main(["--task", "compare-modes", "--episodes", "10", "--out", str(tmp_path / "r"),
                       "--modes", "1,designed:/nonexistent"]) == 2
    assert cli.main(["design-probe", "--out", str(tmp_path / "x"), "--phis", "0,2"]) == 2
    assert cli.main(["design-probe", "--out", "/nonexistent/dir/x"]) == 2
    short = tmp_path / "short"
    short.mkdir()
    result = {"schema": design.SCHEMA, "complete": True,
              "mode": design.paper_design(2, SHORT_PROBE).mode(SHORT_PROBE).as_dict()}
    (short / "design.json").write_text(json.dumps(result))
    with pytest.raises(InputError, match="tests only"):
        design.load(str(short))
    assert not os.path.exists(tmp_path / "d") and not os.path.exists(tmp_path / "r")


def test_the_c_engine_information_is_identifiabilitys(tmp_path):
    """Same C-engine episodes, same numbers: the design's central information of Mode 2 on
    the short probe equals the identifiability study's (both difference the same episodes
    at phi +- h); the one-sided ones agree with it to O(h) on this smooth case."""
    eng = design.NativeEngine(str(tmp_path), SHORT_PROBE)
    mode = probes.mode(2)
    plan = probes.plan(2, probe=SHORT_PROBE)
    res = design.information(eng, [(mode, plan, (0.5,), 0.05)], 1e-3)[0]
    assert res["fault"] == ""
    episodes = identifiability.NativeEpisodes(None, probe=SHORT_PROBE, sim=eng.sim)
    s = episodes.sensitivity(2, 0.5, 0.05)
    np.testing.assert_allclose(res["central"][0], identifiability.fisher_information(s, 1e-3), rtol=1e-9)
    assert 0.5 < res["forward"][0] / res["backward"][0] < 2.0
    assert math.isfinite(res["worst_information"]) and res["worst_information"] > 0
    # A second call reads the cached episodes.
    assert design.information(eng, [(mode, plan, (0.5,), 0.05)], 1e-3)[0] == res


def test_the_mjx_engine_batches_pads_and_checks_each_episode():
    """MJXEngine's bookkeeping on a stand-in simulator: jobs go out in batches of `envs`
    (the last one padded), each with its own plan, and come back in order with their faults."""
    calls = []

    class FakeSim:
        impl = "fake"

        def rollout(self, stiffness, actions, q0, tcp0, pinned):
            calls.append((len(stiffness), actions.shape))
            n = len(stiffness)
            feats = np.log10(stiffness)[:, None, None] * np.ones((n, PROBE.steps, 75))
            state = np.zeros((n, PROBE.steps, 22))
            state[:, :, 14:17] = feats[:, :, 36:39]  # the TCP on the grasped node (vertex 24)
            state[pinned.astype(bool), 40:, 14] += 0.02  # pinned plans "lose the grasp"
            return {"features": feats, "state": state, "nodes0": np.zeros((n, 25, 3)), "action": actions}

    engine = design.MJXEngine("fake", 4, sim=FakeSim())
    plans = {m: probes.plan(m, q0=ZERO_Q) for m in (1, 2)}
    jobs = [(probes.mode(m), plans[m], phi) for m in (2, 1, 2) for phi in (0.0, 0.5)]
    got = engine.episodes(jobs)
    assert calls == [(4, (4, PROBE.steps, 4)), (4, (4, PROBE.steps, 4))]
    for (mode, _, phi), (features, fault) in zip(jobs, got, strict=True):
        np.testing.assert_allclose(features[0, 0], 4.0 + 2.0 * phi)
        assert ("slipped" in fault) == mode.pinned
