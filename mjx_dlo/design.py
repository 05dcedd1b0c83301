"""Optimal probe design: the open-loop probe with the largest worst-case Fisher information on phi.

The family (`Design`) is the paper's motion (descend, close the gripper, lift, drag, hold;
`mjx_dlo.probes`) with its free parameters:

  grasp_vertex    the grasped vertex (even: the 25 tracked nodes are the even vertices, so
                  the grasp check of `data.faults` reads the grasped point itself)
  pinned          vertex 0 pinned to the table, or free ends
  heading         drag direction in the table plane [rad] from +x (across the cable, away
                  from the robot) toward +y; free ends only: a pinned probe drags on the
                  circle about the pin (a straight drag would stretch the cable)
  drag            drag distance [m]
  lift            lift of the grasped point before the drag [m]
  drag_start,     when the drag starts and how long it takes [s] (its speed); the hold runs
  drag_duration   from its end to the end of the 8 s episode (81 records, the estimators'
                  contract)

Modes 1-3 are points of the family (`paper_design`). A design is within the robot's limits
(`prepare`) when its scripted path never asks the controller for more than
`controller.MAX_STEP` per control step (0.2 m/s: the lift and drag durations are lengthened
to satisfy it, `Space.repair`), every waypoint is reachable by the Panda with the hand in
the grasp orientation (`controller.initial_posture`), and the grasp holds (`data.faults`:
slip <= 5 mm, finite) in every simulated episode of it.

The objective is the worst case over the stiffness range: the smallest Fisher information
(`identifiability`: i.i.d. Gaussian node noise sigma, central differences in phi) over a
grid of phi, i.e. the largest Cramer-Rao bound. Gradients of it in the design parameters
would be second derivatives through stick-slip contact (jvp of the sensitivity), which
`identifiability` already finds disagreeing with differences at contact events, and the
GPU's MuJoCo Warp has no derivatives at all; so the search is batched and gradient-free: a
cross-entropy search whose every round simulates all candidates x phis x (phi +- h) at
once (one vmapped MJX rollout per `envs` episodes; or one episode at a time in the C
engine, each cached). Round 0 is uniform over the space plus modes 1-3 themselves; each
later round samples around the best quarter (`elite`). The best `finalists` are then
re-measured on a finer phi grid beside modes 1-3 in the same engine, with the difference
step checked at h / 2 at their worst stiffness (a probe whose information is an artefact
of a contact switching between phi - h and phi + h fails it), and the best that passes is
the design. (Each information is the smaller of the forward and the backward difference's:
see `information`.)

`python -m mjx_dlo design-probe --out DIR` runs it (`command`): DIR/search.json (every
candidate of every round), DIR/design.json (the chosen probe as a `probes.Mode`, its bound
beside modes 1-3, the gain over Mode 1), DIR/design.md and DIR/design.png. A finished round
is kept in search.json, so a killed run continues with the next round. The probe is then a
mode: `generate --mode designed:DIR`, `train.py --task compare-modes --modes
1,2,3,designed:DIR`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from mjx_dlo import identifiability as ident
from mjx_dlo import probes
from mjx_dlo.config import CABLE, MODES, PROBE, SCENE, SHORT_PROBE, Probe, stiffness_from_phi
from mjx_dlo.controller import MAX_STEP
from mjx_dlo.errors import InputError

SCHEMA = 1
"""Version of design.json's layout."""


@dataclasses.dataclass(frozen=True)
class Design:
    """One open-loop probe of the family (see the module docstring)."""

    grasp_vertex: int
    pinned: bool
    heading: float
    drag: float
    lift: float
    drag_start: float
    drag_duration: float

    def mode(self, base: Probe = PROBE) -> probes.Mode:
        """The probe as a mode: `base`'s approach and gripper timing, this lift, drag and timing.

        The lift starts when the gripper has closed and lasts the base probe's lift time, or
        longer where the controller's speed limit needs it."""
        lift_end = base.t_close[1] + max(base.t_lift[1] - base.t_lift[0], shortest_move(self.lift))
        probe = dataclasses.replace(base, lift=self.lift, drag=self.drag, t_lift=(base.t_close[1], lift_end),
                                    t_drag=(self.drag_start, self.drag_start + self.drag_duration))
        return probes.Mode("designed", self.grasp_vertex, self.pinned, self.heading, probe)

    def as_dict(self) -> dict:
        return probes.json_ready(dataclasses.asdict(self))


def paper_design(number: int, base: Probe = PROBE) -> Design:
    """Mode 1, 2 or 3 as a point of the family (its plan is the mode's own: tests check)."""
    m = probes.mode(number)
    return Design(m.grasp_vertex, m.pinned, 0.0, base.drag, base.lift, base.t_drag[0],
                  base.t_drag[1] - base.t_drag[0])


STEP_RATIO = (0.75, 1.0 / 0.75)
"""A finalist's information at step h / 2 over that at h must lie in this range at every
stiffness of the final grid, or the design is a difference artefact and not chosen."""

SPEED_MARGIN = 0.95
"""Fraction of the controller's per-step limit a scripted path may use."""


def shortest_move(distance: float, hz: float = SCENE.control_hz) -> float:
    """Shortest duration [s] of a minimum-jerk move of `distance` [m] whose per-control-step
    displacement stays within SPEED_MARGIN x MAX_STEP: its peak speed is 1.875 distance / T."""
    return 1.875 * abs(distance) / (SPEED_MARGIN * MAX_STEP * hz)


@dataclasses.dataclass(frozen=True)
class Space:
    """The design space: ranges within the robot's limits and the cable's."""

    free_vertices: tuple[int, int] = (4, 24)
    """Grasp vertices with free ends (even). A free cable is symmetric about its midpoint
    (vertex 24), and the drag heading takes either sign, so vertices 24-44 repeat 4-24
    mirrored. Vertex 4 is 8 cm from the end: the 5 cm pads stay on the cable."""
    pinned_vertices: tuple[int, int] = (12, 44)
    """Grasp vertices with vertex 0 pinned: at least a quarter of the cable from the pin, so
    that the drag's arc about the pin turns the grasp by less than a right angle."""
    heading: tuple[float, float] = (-math.pi / 2, math.pi / 2)
    """Drag heading [rad] (free ends): +-90 degrees drags along the cable."""
    drag: tuple[float, float] = (0.03, 0.30)
    """Drag distance [m]; the Panda's reach (checked) ends the longer ones."""
    lift: tuple[float, float] = (0.005, 0.10)
    """Lift [m]: at 5 mm the pads clear the table by 6.5 mm."""
    drag_duration: tuple[float, float] = (0.5, 4.0)
    """Drag time [s] before the speed limit's repair (`repair`)."""
    min_hold: float = 0.5
    """Shortest hold after the drag [s], so that every probe records the settling."""

    def vertices(self, pinned: bool) -> np.ndarray:
        lo, hi = self.pinned_vertices if pinned else self.free_vertices
        return np.arange(lo + lo % 2, hi + 1, 2)

    def repair(self, design: Design, base: Probe = PROBE) -> Design:
        """The same probe made to fit the episode and the speed limit: the drag lasts at
        least `shortest_move`, starts after the lift and ends `min_hold` before the episode."""
        lift_end = design.mode(base).probe.t_lift[1]
        latest_end = base.duration - self.min_hold
        duration = min(max(design.drag_duration, shortest_move(design.drag)), latest_end - lift_end)
        start = min(max(design.drag_start, lift_end), latest_end - duration)
        return dataclasses.replace(design, drag_duration=float(duration), drag_start=float(start))

    def decode(self, unit: np.ndarray, pinned: bool, vertex: int, base: Probe = PROBE) -> Design:
        """A design from unit coordinates (5,) in [0, 1]: heading, drag, lift, drag
        duration, and the drag start as a fraction of the slack before the latest start."""
        u = np.clip(np.asarray(unit, np.float64), 0.0, 1.0)

        def lerp(r, x):
            return float(r[0] + (r[1] - r[0]) * x)

        heading = 0.0 if pinned else lerp(self.heading, u[0])  # a pinned probe drags on its arc
        raw = Design(int(vertex), bool(pinned), heading, lerp(self.drag, u[1]),
                     lerp(self.lift, u[2]), 0.0, lerp(self.drag_duration, u[3]))
        fitted = self.repair(raw, base)  # duration fixed, start at the earliest
        lift_end = fitted.drag_start
        slack = base.duration - self.min_hold - fitted.drag_duration - lift_end
        return dataclasses.replace(fitted, drag_start=float(lift_end + u[4] * max(slack, 0.0)))


SPACE = Space()
SHORT_SPACE = Space(drag=(0.01, 0.05), lift=(0.003, 0.02), drag_duration=(0.2, 0.4), min_hold=0.1)
"""For the 1.2 s short probe (tests, `--probe short`)."""
PROBES = {"paper": (PROBE, SPACE), "short": (SHORT_PROBE, SHORT_SPACE)}


def prepare(designs: list[Design], base: Probe = PROBE, space: Space = SPACE) -> list[tuple[dict | None, str]]:
    """Per design: its plan (`probes.plan`) and '' when it is within the robot's limits
    before any physics, else (None, why not). The reach of every waypoint of every design
    (start, end of the lift, four points of the drag) is solved in one batch."""
    from mjx_dlo.controller import reach

    checked, targets = [], []
    for d in designs:
        mode = d.mode(base)
        fault = ""
        if d.grasp_vertex % 2 or d.grasp_vertex not in space.vertices(d.pinned):
            fault = f"grasp vertex {d.grasp_vertex} outside the space"
        elif mode.probe.t_drag[1] > base.duration - space.min_hold + 1e-9:
            fault = "the drag ends too late"
        # The plan without its start posture, which the batched reach below solves.
        plan = probes.plan(mode, probe=base, q0=np.zeros(7, np.float32))
        if not fault and np.abs(plan["actions"][:, 1:]).max() > MAX_STEP:
            fault = "faster than the controller's per-step limit"
        grasp = probes.rest_vertex(mode.grasp_vertex)
        pivot = probes.rest_vertex(0) if mode.pinned else None
        when = np.r_[0.0, mode.probe.t_lift[1], np.linspace(*mode.probe.t_drag, 5)[1:]]
        checked.append((plan, fault, len(targets), when))
        targets += [np.asarray(probes.tcp_path(t, grasp, mode.probe, pivot, mode.heading), np.float32) for t in when]
    q, ok = reach(np.array(targets))
    out = []
    for plan, fault, first, when in checked:
        missed = [t for t, good in zip(when, ok[first:first + len(when)], strict=True) if not good]
        if not fault and missed:
            fault = f"out of the Panda's reach at t = {missed[0]:.2f} s"
        if fault:
            out.append((None, fault))
            continue
        out.append((plan | {"q0": q[first]}, ""))  # t = 0 of the path is the start TCP
    return out


# -- engines: episodes of (mode, phi) ------------------------------------------------------
class NativeEngine:
    """The C engine, one episode at a time; each cached under `root` by mode and phi."""

    name = "native"

    def __init__(self, root: str, base: Probe = PROBE, max_slip: float = 5e-3):
        from mjx_dlo.native import NativeSimulator

        self.sim, self.base, self.max_slip = NativeSimulator(probe=base), base, max_slip
        self.root = os.path.join(root, f"native-{ident.config_key(CABLE, SCENE, base)}")
        os.makedirs(self.root, exist_ok=True)

    def episodes(self, jobs: list[tuple[probes.Mode, dict, float]]) -> list[tuple[np.ndarray, str]]:
        """(features (T, 75) float64, fault '' or why) per (mode, plan, phi)."""
        from mjx_dlo import data

        out = []
        for mode, plan, phi in jobs:
            path = os.path.join(self.root, f"{ident.config_key(mode.as_dict())}-phi{phi:+.6f}.npz")

            def run(mode=mode, plan=plan, phi=phi):
                ep = self.sim.episode(float(stiffness_from_phi(phi)), **plan)
                fault = data.faults({k: np.asarray(ep[k])[None] for k in ("features", "state", "nodes0")}, mode,
                                    self.max_slip, self.base)[0]
                return {"features": np.asarray(ep["features"], np.float64), "fault": np.asarray(fault)}

            r = ident.cached(path, run)
            out.append((r["features"], str(r["fault"])))
        return out


class MJXEngine:
    """MJX (jax or warp), `envs` episodes per vmapped rollout, each with its own plan."""

    def __init__(self, impl: str, envs: int, base: Probe = PROBE, max_slip: float = 5e-3, sim=None):
        from mjx_dlo.sim import Simulator

        self.sim = sim if sim is not None else Simulator(impl=impl, probe=base, nworld=envs)
        self.name, self.envs, self.base, self.max_slip = self.sim.impl, envs, base, max_slip

    def episodes(self, jobs: list[tuple[probes.Mode, dict, float]]) -> list[tuple[np.ndarray, str]]:
        from mjx_dlo import data

        out = []
        for first in range(0, len(jobs), self.envs):
            chunk = jobs[first:first + self.envs]
            padded = chunk + [chunk[-1]] * (self.envs - len(chunk))  # one compiled batch size
            stacked = {k: np.stack([p[k] for _, p, _ in padded]) for k in ("actions", "q0", "tcp0", "pinned")}
            eps = self.sim.rollout(stiffness_from_phi(np.array([phi for _, _, phi in padded])), **stacked)
            for i, (mode, _, _) in enumerate(chunk):
                fault = data.faults({k: np.asarray(eps[k][i:i + 1]) for k in ("features", "state", "nodes0")},
                                    mode, self.max_slip, self.base)[0]
                out.append((np.asarray(eps["features"][i], np.float64), fault))
        return out


def engine(kind: str, root: str, envs: int, base: Probe):
    if kind == "native":
        return NativeEngine(root, base)
    return MJXEngine(kind, envs, base)


# -- the objective -------------------------------------------------------------------------
def information(eng, items: list[tuple[probes.Mode, dict, tuple[float, ...], float]], sigma: float) -> list[dict]:
    """Per (mode, plan, phis, h): the Fisher information on phi at each of its phis, and the
    first fault of its episodes. All items' episodes (3 per phi: phi - h, phi, phi + h) go
    to the engine as one batch.

    The information counted (`information`) is the smaller of the two one-sided
    differences' (`forward`, `backward`): where a contact switches or the rod buckles
    between two of the three stiffnesses, the trajectory jumps, and a difference across the
    jump reads an enormous, spurious sensitivity that a search would chase; the other side
    does not see it. On smooth responses the two agree with the central difference
    (`central`, kept beside them) to O(h)."""
    jobs, spans = [], []
    for mode, plan, phis, h in items:
        spans.append((len(jobs), [float(p) for p in phis], h))
        jobs += [(mode, plan, float(p) + s * h) for p in phis for s in (-1, 0, 1)]
    results = eng.episodes(jobs) if jobs else []
    out = []
    for first, phis, h in spans:
        part = results[first:first + 3 * len(phis)]
        fault = next((f for _, f in part if f), "")
        row = {"fault": fault, "information": [], "forward": [], "backward": [], "central": [],
               "worst_information": None}
        if not fault:
            for j in range(len(phis)):
                lo, mid, hi = (part[3 * j + k][0] for k in range(3))
                forward = ident.fisher_information((hi - mid) / h, sigma)
                backward = ident.fisher_information((mid - lo) / h, sigma)
                row["forward"].append(forward)
                row["backward"].append(backward)
                row["central"].append(ident.fisher_information(ident.central_difference(hi, lo, h), sigma))
                row["information"].append(min(forward, backward))
            row["worst_information"] = min(row["information"])
        out.append(row)
    return out


# -- the search ----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Settings of `python -m mjx_dlo design-probe` (one per option)."""

    rounds: int = 4
    """Cross-entropy rounds (round 0 uniform over the space)."""
    candidates: int = 64
    """Designs simulated per round."""
    phis: tuple[float, ...] = (0.0, 0.5, 1.0)
    """Stiffness grid of the search's worst case (identifiability finds the bound worst at
    the soft end, phi 0, for every mode)."""
    final_phis: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    """The finer grid the finalists and modes 1-3 are compared on."""
    finalists: int = 3
    """Best distinct candidates re-measured on `final_phis`."""
    elite: float = 0.25
    """Fraction of a round's valid candidates that the next round samples around."""
    sigma: float = 1e-3
    """Node noise of the Fisher information [m]."""
    h: float = ident.DEFAULT_H
    """Central-difference step in phi."""
    seed: int = 0
    """Root of the rounds' jax.random keys."""
    probe: str = "paper"
    """Base probe: paper (8 s) or short (1.2 s, tests)."""

    def __post_init__(self):
        if self.rounds < 1 or self.candidates < 2 or self.finalists < 1:
            raise InputError("need at least 1 round, 2 candidates and 1 finalist")
        if not 0 < self.elite <= 1:
            raise InputError(f"elite fraction {self.elite} must be in (0, 1]")
        for grid in (self.phis, self.final_phis):
            if not grid or any(not 0 <= p <= 1 for p in grid):
                raise InputError(f"stiffness grid {grid} must be values of phi in [0, 1]")
        if not (math.isfinite(self.sigma) and self.sigma > 0):
            raise InputError(f"sigma {self.sigma} must be a positive number")
        if not 0 < self.h <= 0.25:
            raise InputError(f"difference step h {self.h} must be in (0, 0.25]")
        if self.probe not in PROBES:
            raise InputError(f"unknown probe {self.probe!r}: choose one of {', '.join(PROBES)}")


def sample(key, config: SearchConfig, space: Space, base: Probe, elite: list[Design] | None) -> list[Design]:
    """`config.candidates` designs: uniform (no elite), else around the elite: the unit
    coordinates from a Gaussian fitted to the elite's (std floored at 0.05), pin and vertex
    from a random elite member, the vertex moved by a rounded Gaussian of 2 vertices (and
    the pin switched with probability 0.1)."""
    import jax

    n = config.candidates
    k_unit, k_pin, k_vertex, k_parent, k_flip, k_step = jax.random.split(key, 6)
    if not elite:
        unit = np.asarray(jax.random.uniform(k_unit, (n, 5)))
        pinned = np.asarray(jax.random.bernoulli(k_pin, 0.5, (n,)))
        pick = np.asarray(jax.random.uniform(k_vertex, (n,)))
        vertices = [space.vertices(bool(p))[int(u * len(space.vertices(bool(p))))] for p, u in zip(pinned, pick,
                                                                                                  strict=True)]
    else:
        coords = np.array([encode(d, space, base) for d in elite])
        mean, std = coords.mean(0), np.maximum(coords.std(0), 0.05)
        unit = np.clip(mean + std * np.asarray(jax.random.normal(k_unit, (n, 5))), 0.0, 1.0)
        parents = np.asarray(jax.random.randint(k_parent, (n,), 0, len(elite)))
        flips = np.asarray(jax.random.bernoulli(k_flip, 0.1, (n,)))
        steps = np.rint(2.0 * np.asarray(jax.random.normal(k_step, (n,)))).astype(int)
        pinned, vertices = [], []
        for parent, flip, step in zip(parents, flips, steps, strict=True):
            p = elite[parent].pinned != bool(flip)
            allowed = space.vertices(p)
            v = int(np.clip(elite[parent].grasp_vertex + 2 * step, allowed[0], allowed[-1]))
            pinned.append(p)
            vertices.append(v)
    return [space.decode(u, bool(p), int(v), base) for u, p, v in zip(unit, pinned, vertices, strict=True)]


def encode(design: Design, space: Space, base: Probe = PROBE) -> np.ndarray:
    """Unit coordinates (5,) of a design (the inverse of `Space.decode` on its image)."""
    def frac(r, x):
        return (x - r[0]) / (r[1] - r[0])

    lift_end = design.mode(base).probe.t_lift[1]
    slack = base.duration - space.min_hold - design.drag_duration - lift_end
    start = (design.drag_start - lift_end) / slack if slack > 0 else 0.0
    return np.clip([frac(space.heading, design.heading), frac(space.drag, design.drag),
                    frac(space.lift, design.lift), frac(space.drag_duration, design.drag_duration), start], 0.0, 1.0)


def search(out: str, config: SearchConfig = SearchConfig(), engine_kind: str = "native", envs: int = 256,
           log: Callable[[str], None] = lambda s: None, make_engine=None) -> dict:
    """The whole design run into `out` (see the module docstring); returns design.json's content."""
    import jax

    from mjx_dlo import data, figures

    base, space = PROBES[config.probe]
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise InputError(f"output directory {parent} does not exist")
    os.makedirs(out, exist_ok=True)
    spec = probes.json_ready({"schema": SCHEMA, "config": dataclasses.asdict(config), "engine": engine_kind,
                              "space": dataclasses.asdict(space)})
    search_path = os.path.join(out, "search.json")
    state = {"spec": spec, "rounds": [], "complete": False}
    if os.path.exists(search_path):
        with open(search_path) as f:
            old = json.load(f)
        if old.get("spec") != spec:
            raise InputError(f"{out} holds a design search of other settings "
                             f"({data._difference(old.get('spec'), spec)}); choose another --out")
        state = old
    eng = make_engine() if make_engine else engine(engine_kind, os.path.join(out, "cache"), envs, base)
    key = jax.random.key(config.seed)
    references = [(probes.mode(m), probes.plan(m, probe=base)) for m in MODES]
    t_start = time.perf_counter()

    def ranked() -> list[dict]:
        """Every searched design with a worst case, best first."""
        rows = [row for rnd in state["rounds"] for row in rnd["candidates"]
                if row.get("design") and row["worst_information"] is not None]
        return sorted(rows, key=lambda row: -row["worst_information"])

    while len(state["rounds"]) < config.rounds:
        r = len(state["rounds"])
        t0 = time.perf_counter()
        best_rows = ranked()
        elite = [Design(**row["design"]) for row in best_rows[:max(2, int(round(config.elite * len(best_rows))))]]
        designs = sample(jax.random.fold_in(key, r), config, space, base, elite if r else None)
        prepared = prepare(designs, base, space)
        rows = [{"design": d.as_dict(), "fault": fault, "worst_information": None, "information": []}
                for d, (_, fault) in zip(designs, prepared, strict=True)]
        runnable = [i for i, (plan, _) in enumerate(prepared) if plan is not None]
        items = [(designs[i].mode(base), prepared[i][0], config.phis, config.h) for i in runnable]
        items += [(m, plan, config.phis, config.h) for m, plan in references] if r == 0 else []
        results = information(eng, items, config.sigma)
        for i, res in zip(runnable, results, strict=False):
            rows[i].update(res)
        if r == 0:
            rows += [{"reference": m.label, "design": None, **res}
                     for (m, _), res in zip(references, results[len(runnable):], strict=True)]
        state["rounds"].append({"round": r, "seconds": time.perf_counter() - t0, "candidates": rows,
                                "beyond_limits": len(designs) - len(runnable),
                                "episodes": 3 * len(items) * len(config.phis),
                                "grasp_faults": sum(1 for i in runnable if rows[i]["fault"])})
        ident.write_json(search_path, state)
        found = [row["worst_information"] for row in rows if row.get("design") and row["worst_information"]]
        log(f"round {r}: {len(runnable)} of {len(designs)} designs within the limits, "
            f"{state['rounds'][-1]['grasp_faults']} lost the grasp, best worst-case CRB "
            f"{ident.cramer_rao(max(found)) if found else float('inf'):.4g}, {time.perf_counter() - t0:.0f} s")

    # The finalists on the finer grid beside modes 1-3, and each finalist's difference step
    # checked at h / 2 at every stiffness of that grid: one batch.
    finalists: list[tuple[Design, float]] = []
    for row in ranked():
        d = Design(**row["design"])
        if all(d != f for f, _ in finalists):
            finalists.append((d, row["worst_information"]))
        if len(finalists) == config.finalists:
            break
    if not finalists:
        raise InputError("no candidate design was within the limits with a holding grasp: widen the search")
    t0 = time.perf_counter()
    final_plans = prepare([d for d, _ in finalists], base, space)
    n, k = len(finalists), len(references)
    items = [(d.mode(base), plan, config.final_phis, config.h) for (d, _), (plan, _) in zip(finalists, final_plans,
                                                                                          strict=True)]
    items += [(m, plan, config.final_phis, config.h) for m, plan in references]
    items += [(d.mode(base), plan, config.final_phis, config.h / 2)
              for (d, _), (plan, _) in zip(finalists, final_plans, strict=True)]
    measured = information(eng, items, config.sigma)
    final, halves = measured[:n + k], measured[n + k:]
    checks = []
    for full, half in zip(final[:n], halves, strict=True):
        fault = full["fault"] or half["fault"]
        ratios = [] if fault else [b / a for a, b in zip(full["information"], half["information"], strict=True)]
        checks.append({"h": config.h, "fault": fault, "ratio_h_half_over_h": ratios,
                       "passed": bool(ratios) and all(STEP_RATIO[0] <= r <= STEP_RATIO[1] for r in ratios)})
    passed = [i for i, c in enumerate(checks) if c["passed"]]
    if not passed:
        raise InputError("no finalist passed the difference-step check (its information changed by more than "
                         "25 % between h and h/2 at some stiffness): more --finalists or --rounds")
    chosen = max(passed, key=lambda i: final[i]["worst_information"])
    design, best = finalists[chosen][0], final[chosen]
    table = {"designed": best, **{m.label: res for (m, _), res in zip(references, final[n:], strict=True)}}
    crb = {k: [ident.cramer_rao(x) for x in v["information"]] if v["information"] else None for k, v in table.items()}
    worst = {k: max(v) if v else None for k, v in crb.items()}
    result = probes.json_ready({
        "schema": SCHEMA, "complete": True, "mode": design.mode(base).as_dict(), "design": design.as_dict(),
        "base_probe": config.probe, "engine": eng.name, "sigma_m": config.sigma, "h_phi": config.h,
        "phi_grid": list(config.final_phis), "crb_phi": crb, "worst_crb_phi": worst,
        "faults": {k: v["fault"] for k, v in table.items() if v["fault"]},
        "gain_over_mode1": {
            "worst_crb_ratio": worst["1"] / worst["designed"] if worst.get("1") else None,
            "worst_information_ratio": best["worst_information"] / table["1"]["worst_information"]
            if table["1"]["worst_information"] else None},
        "finalists": [{"design": d.as_dict(), "worst_crb_phi": ident.cramer_rao(f["worst_information"])
                       if f["worst_information"] else None, "fault": f["fault"], "step_check": c}
                      for (d, _), f, c in zip(finalists, final, checks, strict=False)],
        "step_check": checks[chosen], "final_seconds": time.perf_counter() - t0,
        "search_seconds": sum(rnd["seconds"] for rnd in state["rounds"]),
        "wall_s_this_invocation": time.perf_counter() - t_start,
        "search_episodes": sum(rnd["episodes"] for rnd in state["rounds"]),
        "environment": data.environment(),
    })
    state["complete"] = True
    ident.write_json(search_path, state)
    ident.write_json(os.path.join(out, "design.json"), result)
    write_markdown(os.path.join(out, "design.md"), result)
    figures.design_probe(result, state, os.path.join(out, "design.png"))
    return result


def write_markdown(path: str, result: dict) -> None:
    d = result["design"]
    rows = ["| probe | " + " | ".join(f"phi {p:g}" for p in result["phi_grid"]) + " | worst |",
            "| --- |" + " --- |" * (len(result["phi_grid"]) + 1)]
    for name, crb in result["crb_phi"].items():
        label = "designed" if name == "designed" else f"Mode {name}"
        cells = [f"{c:.4f}" for c in crb] if crb else ["fault"] * len(result["phi_grid"])
        worst = result["worst_crb_phi"][name]
        rows.append(f"| {label} | " + " | ".join(cells) + f" | {worst:.4f} |" if worst else f"| {label} | - |")
    gain = result["gain_over_mode1"]
    lines = [
        f"# Designed probe ({result['engine']} engine, sigma {result['sigma_m'] * 1e3:g} mm)", "",
        f"Grasp vertex {d['grasp_vertex']} ({'vertex 0 pinned' if d['pinned'] else 'free ends'}), heading "
        f"{math.degrees(d['heading']):.1f} deg, drag {d['drag'] * 100:.1f} cm over {d['drag_duration']:.2f} s from "
        f"t = {d['drag_start']:.2f} s, lift {d['lift'] * 100:.1f} cm.", "",
        "Cramer-Rao bound on phi (std, 1 / sqrt(I)) by stiffness:", "", *rows, "",
        f"Gain over Mode 1: worst-case bound {gain['worst_crb_ratio']:.2f}x smaller, worst-case Fisher information "
        f"{gain['worst_information_ratio']:.2f}x larger.", "",
    ]
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(lines))
    os.replace(path + ".tmp", path)


# -- a designed probe as a mode ------------------------------------------------------------
def load(directory: str) -> probes.Mode:
    """The designed probe of a finished `design-probe` run (DIR/design.json) as a mode."""
    path = os.path.join(directory, "design.json")
    if not os.path.isfile(path):
        raise InputError(f"{directory} holds no design.json: run `python -m mjx_dlo design-probe --out {directory}`")
    try:
        with open(path) as f:
            result = json.load(f)
        if result.get("schema") != SCHEMA or not result.get("complete"):
            raise ValueError("not a finished design of this schema")
        mode = probes.Mode.from_dict(result["mode"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path} is not a design-probe result ({e})") from None
    if mode.number != "designed" or mode.probe is None or mode.probe.steps != PROBE.steps:
        raise InputError(f"{path}: the design must be a full {PROBE.duration:g} s probe of {PROBE.steps} records "
                         "(a --probe short design is for tests only)")
    return mode


def command(args) -> dict:
    """`python -m mjx_dlo design-probe`."""
    config = SearchConfig(rounds=args.rounds, candidates=args.candidates, phis=args.phis, final_phis=args.final_phis,
                          finalists=args.finalists, sigma=args.sigma_mm * 1e-3, h=args.h, seed=args.seed,
                          probe=args.probe)
    kind = args.engine
    if kind == "auto":
        from mjx_dlo.sim import resolve_impl

        kind = resolve_impl("auto")
    result = search(args.out, config, kind, args.envs, log=lambda s: print(s, file=sys.stderr, flush=True))
    return {"out": os.path.join(args.out, "design.json"), "design": result["design"],
            "worst_crb_phi": result["worst_crb_phi"], "gain_over_mode1": result["gain_over_mode1"]}
