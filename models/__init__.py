"""Flax modules of mjx_dlo: the paper's 1D-CNN stiffness estimator (`models.cnn`), the
trajectory-aware estimator (`models.trajectory`) and the dual-stream Brax PPO networks
(`models.policy`) of active perception."""

from models.cnn import StiffnessCNN
from models.trajectory import TrajectoryEstimator

__all__ = ["StiffnessCNN", "TrajectoryEstimator"]
