"""DOMINO: decomposed mutual information optimization for generalized context in meta-RL."""

__version__ = "0.1.0"
