"""Context encoder, multi-head probabilistic ensemble and the world model built from them."""

from domino.models.encoder import ContextEncoder, MomentumEncoder
from domino.models.ensemble import MultiHeadEnsemble, soft_bound_logvar
from domino.models.world_model import WorldModel

__all__ = ["ContextEncoder", "MomentumEncoder", "MultiHeadEnsemble", "WorldModel", "soft_bound_logvar"]
