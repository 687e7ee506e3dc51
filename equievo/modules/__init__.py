"""Networks: subequivariant layers (Eq. 2, Eqs. 41-45), frames (Eqs. 5-12), policies and critics."""

from equievo.modules.actor import CoEvolutionActor, StageActions, StageHeads
from equievo.modules.critic import CoEvolutionCritic
from equievo.modules.factories import FRAMES, METHOD_NAMES, graph_dims, make_actor, make_critic, make_frame
from equievo.modules.frames import (
    GoalFrame,
    HeadingFrame,
    IdentityFrame,
    LocalReferenceFrame,
    canonicalize,
    orthonormal_frame,
)
from equievo.modules.graph_conv import JSMLP, GraphConvLayer, GraphConvNet
from equievo.modules.heads import MaskedNodeCategorical, MaskedNormal, stage_distribution
from equievo.modules.message_passing import SubequivariantGNN, SubequivariantMessagePassing
from equievo.modules.normalizer import GraphObsNormalizer
from equievo.modules.subequivariant import SubequivariantFunction

__all__ = [
    "CoEvolutionActor",
    "CoEvolutionCritic",
    "FRAMES",
    "GoalFrame",
    "GraphConvLayer",
    "GraphConvNet",
    "GraphObsNormalizer",
    "HeadingFrame",
    "IdentityFrame",
    "JSMLP",
    "LocalReferenceFrame",
    "METHOD_NAMES",
    "MaskedNodeCategorical",
    "MaskedNormal",
    "SubequivariantFunction",
    "SubequivariantGNN",
    "StageActions",
    "StageHeads",
    "SubequivariantMessagePassing",
    "canonicalize",
    "graph_dims",
    "make_actor",
    "make_critic",
    "make_frame",
    "orthonormal_frame",
    "stage_distribution",
]
