"""A smooth synthetic cable for the tracks tests and the notebooks' tiny runs (not physics):
node positions are a continuous function of the arc coordinate s in [0, 1], time t and phi,
so that it can be sampled at any number of points and any frame rate, and a 1D CNN trained
on its 25-node, 10 Hz samples can be pointed at resampled copies."""

from __future__ import annotations

import numpy as np

from mjx_dlo import probes
from mjx_dlo.config import CABLE, PROBE, SCENE


def rest(s: np.ndarray) -> np.ndarray:
    """(n, 3) rest positions of arc coordinates s: the model's cable along y."""
    cx, cy, cz = SCENE.cable_center
    return np.stack([np.full_like(s, cx), cy - CABLE.length / 2 + s * CABLE.length, np.full_like(s, cz + CABLE.radius)], -1)


def positions(s: np.ndarray, t: np.ndarray, phi: float, grasp: float = 0.5) -> np.ndarray:
    """(T, n, 3): a drag across the cable whose bent length grows with phi."""
    u = np.clip((t - 2.6) / 3.4, 0.0, 1.0)
    drag = 0.03 * (10 * u**3 - 15 * u**4 + 6 * u**5)
    lift = 0.01 * np.clip((t - 2.2) / 0.4, 0.0, 1.0)
    width = 0.08 + 0.3 * phi
    k = np.exp(-(((s - grasp) / width) ** 2))
    d = np.stack([drag[:, None] * (k + 0.05)[None], 0.3 * drag[:, None] * ((s - grasp) * k)[None],
                  lift[:, None] * k[None]], -1)
    return rest(s)[None] + d


def rollout(mode: int):
    """A `data.generate` rollout of the field at the model's 25 nodes and 10 Hz."""
    grasp_vertex = probes.mode(mode).grasp_vertex
    s_nodes = np.asarray(CABLE.tracked_vertices, float) / CABLE.segments
    t = np.arange(PROBE.steps) / SCENE.control_hz

    def run(stiffness):
        phi = (np.log10(stiffness) - 4.0) / 2.0
        feats, nodes0, state = [], [], np.zeros((len(stiffness), PROBE.steps, 22), np.float32)
        for b, p in enumerate(phi):
            pos = positions(s_nodes, t, float(p), grasp_vertex / CABLE.segments)
            nodes0.append(pos[0])
            feats.append((pos - pos[:1]).reshape(PROBE.steps, -1))
            state[b, :, 14:17] = pos[:, grasp_vertex // CABLE.tracked_stride]
        return {"features": np.asarray(feats, np.float32), "state": state,
                "action": np.zeros((len(stiffness), PROBE.steps, 4), np.float32),
                "nodes0": np.asarray(nodes0, np.float32)}

    return run
