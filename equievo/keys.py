"""Every TensorDict key equievo reads or writes, declared once.

Components take these constants as constructor defaults, so a user can remap any
of them (``set_keys`` on losses, ``*_key`` arguments elsewhere). Nested keys are
tuples. The layout of each entry (shape, dtype, meaning) is documented in
``docs/design.md``; ``B`` is the batch size and ``N`` the padded node count
(``max_nodes``).
"""

from __future__ import annotations

from tensordict.utils import NestedKey

# --- morphology: a padded tree, one row per node (docs/design.md §1) -------------
MORPHOLOGY: NestedKey = "morphology"
NODE_MASK: NestedKey = (MORPHOLOGY, "node_mask")  # [B, N] bool
PARENT: NestedKey = (MORPHOLOGY, "parent")  # [B, N] int64, -1 for root and padding
DEPTH: NestedKey = (MORPHOLOGY, "depth")  # [B, N] int64, root 0
BONE: NestedKey = (MORPHOLOGY, "bone")  # [B, N, 3] float, in the parent's frame
RADIUS: NestedKey = (MORPHOLOGY, "radius")  # [B, N] float
JOINT_MASK: NestedKey = (MORPHOLOGY, "joint_mask")  # [B, N, 3] bool, hinge present
JOINT_AXIS: NestedKey = (MORPHOLOGY, "joint_axis")  # [B, N, 3, 3] float, row k = axis k
JOINT_RANGE: NestedKey = (MORPHOLOGY, "joint_range")  # [B, N, 3, 2] float, radians
GEAR: NestedKey = (MORPHOLOGY, "gear")  # [B, N, 3] float

# --- observation: the subequivariant graph (docs/design.md §2) -------------------
OBSERVATION: NestedKey = "observation"
NODE_SCALARS: NestedKey = (OBSERVATION, "node_scalars")  # [B, N, S] invariant
NODE_VECTORS: NestedKey = (OBSERVATION, "node_vectors")  # [B, N, 3, C] world frame
NODE_POSITIONS: NestedKey = (OBSERVATION, "node_positions")  # [B, N, 3] minus root
GRAVITY: NestedKey = (OBSERVATION, "gravity")  # [B, 3] unit vector, (0, 0, -1)
GOAL: NestedKey = (OBSERVATION, "goal")  # [B, 3] goal minus root position
ACTUATOR_MASK: NestedKey = (OBSERVATION, "actuator_mask")  # [B, N, 3] bool

# --- design stages (docs/design.md §3) ------------------------------------------
DESIGN: NestedKey = "design"
STAGE: NestedKey = (DESIGN, "stage")  # [B] int64, see equievo.episode.Stage
STRUCTURE_STEPS_LEFT: NestedKey = (DESIGN, "structure_steps_left")  # [B] int64
ATTRIBUTE_STEPS_LEFT: NestedKey = (DESIGN, "attribute_steps_left")  # [B] int64
STRUCTURE_ACTION: NestedKey = (DESIGN, "structure_action")  # [B, N] int64 in {0,1,2}
STRUCTURE_MASK: NestedKey = (
    DESIGN,
    "structure_mask",
)  # [B, N, 3] bool, the choices sampled from (valid ones if masked)
ATTRIBUTE_ACTION: NestedKey = (DESIGN, "attribute_action")  # [B, N, A] in [-1, 1]
ATTRIBUTE_MASK: NestedKey = (DESIGN, "attribute_mask")  # [B, N, A] bool, entries that change the body
INVALID_ACTIONS: NestedKey = (DESIGN, "invalid_actions")  # [B] int64, episode count

# --- control ---------------------------------------------------------------------
ACTION: NestedKey = "action"  # [B, N, 3] per-hinge torque in [-1, 1]
REWARD: NestedKey = "reward"  # [B, 1]
DONE: NestedKey = "done"  # [B, 1]
TERMINATED: NestedKey = "terminated"  # [B, 1]
TRUNCATED: NestedKey = "truncated"  # [B, 1]
REWARD_TERMS: NestedKey = "reward_terms"  # sub-TensorDict, one [B, 1] entry per term
INFO: NestedKey = "info"
GOALS_REACHED: NestedKey = (INFO, "goals_reached")  # [B, 1] int64, this episode
CONTROL_STEPS: NestedKey = (INFO, "control_steps")  # [B, 1] int64, this episode
END_REASON: NestedKey = (INFO, "end_reason")  # [B, 1] int64, see envs.EndReason

# --- task state: per-episode entries a task env reads back on step (docs/design.md §4)
TASK: NestedKey = "task"
TARGET: NestedKey = (TASK, "target")  # [B, 3] world goal position (navigation), 0 before control
TARGET_DISTANCE: NestedKey = (TASK, "target_distance")  # [B, 1] horizontal root-goal distance

# --- policy and value ------------------------------------------------------------
LOC: NestedKey = "loc"  # [B, N, 3] control mean
SCALE: NestedKey = "scale"  # [B, N, 3] control std
STRUCTURE_LOGITS: NestedKey = (DESIGN, "structure_logits")  # [B, N, 3]
ATTRIBUTE_LOC: NestedKey = (DESIGN, "attribute_loc")  # [B, N, A]
ATTRIBUTE_SCALE: NestedKey = (DESIGN, "attribute_scale")  # [B, N, A]
LOG_PROB: NestedKey = "sample_log_prob"  # [B] sum over the stage's valid nodes (sum of the heads')
# per-head log-probabilities written by TorchRL's ProbabilisticTensorDictModule (its "<sample>_log_prob"
# names); a head whose stage is not the sample's writes 0
CONTROL_LOG_PROB: NestedKey = "action_sample_log_prob"  # [B]
STRUCTURE_LOG_PROB: NestedKey = (DESIGN, "structure_action_log_prob")  # [B]
ATTRIBUTE_LOG_PROB: NestedKey = (DESIGN, "attribute_sample_log_prob")  # [B]
STATE_VALUE: NestedKey = "state_value"  # [B, 1]
ADVANTAGE: NestedKey = "advantage"  # [B, 1]
VALUE_TARGET: NestedKey = "value_target"  # [B, 1]
LRF: NestedKey = "lrf"  # [B, 3, 3], columns e1, e2, e3

# --- loss outputs (equievo.objectives.CoEvolutionPPOLoss), [] scalars --------------
LOSS_OBJECTIVE: NestedKey = "loss_objective"  # negated clipped surrogate
LOSS_CRITIC: NestedKey = "loss_critic"  # critic_coef x value loss
LOSS_ENTROPY: NestedKey = "loss_entropy"  # minus the weighted entropy bonus
ENTROPY: NestedKey = "entropy"  # detached diagnostics from here on
CLIP_FRACTION: NestedKey = "clip_fraction"
APPROX_KL: NestedKey = "approx_kl"
VALUE_CLIP_FRACTION: NestedKey = "value_clip_fraction"
STAGE_STATISTICS: tuple[str, ...] = ("kl", "clip_fraction", "entropy", "count")  # f"{stat}_{stage}"

# --- raw samples behind clamped actions (equievo.modules.CoEvolutionActor) ---------
ACTION_SAMPLE: NestedKey = "action_sample"  # [B, N, 3] unclamped Gaussian sample
ATTRIBUTE_SAMPLE: NestedKey = (DESIGN, "attribute_sample")  # [B, N, A] unclamped sample

# --- TorchRL's own entries that equievo reads -------------------------------------
RESET: NestedKey = "_reset"  # [B] bool, which elements a partial reset restarts
NEXT: NestedKey = "next"  # sub-TensorDict of a step's outputs (reward, done, next observation)

# --- multi-agent tasks (Ants Sumo, docs/design.md §6) ------------------------------
# TorchRL's multi-agent layout: every per-agent entry lives under one nested ``AGENTS``
# group of batch ``[B, M]`` (M agents), holding the single-agent keys above unchanged:
# ``(AGENTS, *keys.NODE_SCALARS)`` is ``[B, M, N, S]``, ``(AGENTS, *keys.ACTION)`` is
# ``[B, M, N, 3]`` and so on, so a single-agent actor or critic runs on ``td[AGENTS]``.
AGENTS: NestedKey = "agents"
AGENT_MORPHOLOGY: NestedKey = (AGENTS, MORPHOLOGY)  # [B, M] sub-TensorDict
AGENT_OBSERVATION: NestedKey = (AGENTS, OBSERVATION)  # [B, M] sub-TensorDict
AGENT_NODE_SCALARS: NestedKey = (AGENTS, *NODE_SCALARS)  # [B, M, N, S]
AGENT_NODE_VECTORS: NestedKey = (AGENTS, *NODE_VECTORS)  # [B, M, N, 3, C]
AGENT_NODE_MASK: NestedKey = (AGENTS, *NODE_MASK)  # [B, M, N]
AGENT_GOAL: NestedKey = (AGENTS, *GOAL)  # [B, M, 3] opponent root minus own root
OPPONENT_VELOCITY: NestedKey = (AGENTS, OBSERVATION, "opponent_velocity")  # [B, M, 3] world
AGENT_STAGE: NestedKey = (AGENTS, *STAGE)  # [B, M] int64
AGENT_STRUCTURE_STEPS_LEFT: NestedKey = (AGENTS, *STRUCTURE_STEPS_LEFT)  # [B, M] int64
AGENT_ATTRIBUTE_STEPS_LEFT: NestedKey = (AGENTS, *ATTRIBUTE_STEPS_LEFT)  # [B, M] int64
AGENT_ATTRIBUTE_ACTION: NestedKey = (AGENTS, *ATTRIBUTE_ACTION)  # [B, M, N, A]
AGENT_ATTRIBUTE_MASK: NestedKey = (AGENTS, *ATTRIBUTE_MASK)  # [B, M, N, A] bool
AGENT_ACTION: NestedKey = (AGENTS, ACTION)  # [B, M, N, 3]
AGENT_REWARD: NestedKey = (AGENTS, REWARD)  # [B, M, 1]
AGENT_REWARD_TERMS: NestedKey = (AGENTS, REWARD_TERMS)  # one [B, M, 1] entry per term
AGENT_DONE: NestedKey = (AGENTS, DONE)  # [B, M, 1]
AGENT_TERMINATED: NestedKey = (AGENTS, TERMINATED)  # [B, M, 1]
AGENT_TRUNCATED: NestedKey = (AGENTS, TRUNCATED)  # [B, M, 1]
AGENT_CONTROL_STEPS: NestedKey = (AGENTS, *CONTROL_STEPS)  # [B, M, 1] int64
AGENT_END_REASON: NestedKey = (AGENTS, *END_REASON)  # [B, M, 1] int64, envs.EndReason
OUTCOME: NestedKey = (AGENTS, INFO, "outcome")  # [B, M, 1] int64, envs.tasks.sumo.outcome.Outcome
ARENA_RADIUS: NestedKey = (INFO, "arena_radius")  # [B, 1] this episode's ring radius
AGENT_RESET: NestedKey = (AGENTS, RESET)  # [B, M] bool, TorchRL's per-group partial reset

#: What every value network reads (equievo's critics, the flat MLP critic): the graph
#: observation, the tree and the stage.
CRITIC_INPUTS: tuple[NestedKey, ...] = (
    NODE_SCALARS,
    NODE_VECTORS,
    NODE_POSITIONS,
    GRAVITY,
    GOAL,
    NODE_MASK,
    PARENT,
    STAGE,
)
#: What every policy reads: the critic's inputs and the structure stage's choice mask.
ACTOR_INPUTS: tuple[NestedKey, ...] = (*CRITIC_INPUTS, STRUCTURE_MASK)


def leaf(key: NestedKey) -> str:
    """The entry name of ``key`` inside its parent sub-TensorDict (its last element).

    Example:
        >>> leaf(NODE_SCALARS)
        'node_scalars'
        >>> leaf(ACTION)
        'action'
    """
    return key[-1] if isinstance(key, tuple) else key
