"""Flax modules of mjx_dlo: the paper's 1D-CNN stiffness estimator (`models.cnn`); the
trajectory-aware estimator and the dual-stream policy of active perception come with issue 4."""

from models.cnn import StiffnessCNN

__all__ = ["StiffnessCNN"]
