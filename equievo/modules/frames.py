"""Reference frames and canonicalisation (paper Eqs. 5-12, §4.4 ablations).

Every frame module returns ``O = [e1, e2, e3]`` (``[B, 3, 3]``, columns) and the
policies project world vectors into it with ``canonicalize`` (Eq. 12,
``z_i <- O^T z_i``). ``orthonormal_frame`` is the Gram-Schmidt process of Eqs. 9-11
with ``e3`` along the gravity axis (``e3 = -g / |g|``, i.e. ``[0, 0, 1]`` for
``g = (0, 0, -1)``). ``e2`` is built from a second equivariant vector ``v`` (Eq. 11),
never as ``e3 x e1``, so the frame is reflection-equivariant (paper Theorem 1; docs/design.md §7).

Degenerate inputs (``orthonormal_frame``):

* ``e1``: if ``u`` has (almost) no horizontal part, the horizontal parts of the
  fallback candidates are blended in, one after another:
  ``a <- a + eps / (|a|^2 + eps) * c_h``. The weights are invariant and the candidates
  equivariant, so the blend is exactly equivariant for every input; when ``|a|^2``
  is much larger than ``eps`` it changes ``a`` by a relative ``eps / |a|^2`` only.
  If every candidate is degenerate too (a scene with no horizontal direction at
  all, where no equivariant choice exists), ``e1`` falls back to the world ``x``
  axis (hard switch below ``tiny``); this is the only non-equivariant branch.
* ``e2``: the same blend over the parts of ``v`` and the candidates orthogonal to
  ``e1`` and ``e3``; if all vanish (every vector lies in one vertical plane, a
  reflection-symmetric scene), ``e2 = e3 x e1`` (a fixed handedness) is used.
* Norms are ``sqrt(|x|^2 + tiny)``, so neither values nor gradients are ever NaN.

Physical reflections (docs/design.md "Reflections"): a mirrored body's angular
velocity and hinge axes are pseudovectors (``-R z``), which would make the frame
non-equivariant under a physical mirror. Given ``pseudo`` (``PseudoChannels``), every
frame builds itself from the true vectors and true scalars only (the LRF's GNN input
and the fallbacks), so ``O -> R O`` for the physical mirror too, and
``frame_handedness`` (``det O``) tells the parity of the scene.
"""

from __future__ import annotations

import torch
from torch import nn

from equievo.modules import native
from equievo.modules.message_passing import SubequivariantGNN
from equievo.modules.packed import PackedGraph
from equievo.modules.pseudo import PseudoChannels


def canonicalize(frame: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
    """Eq. 12: projects world vectors into the frame, ``O^T z``.

    Args:
        frame: ``[B, 3, 3]`` orthonormal frame, columns ``e1, e2, e3``.
        vectors: ``[B, N, 3, C]`` (or ``[B, 3, C]`` / ``[B, 3]``) world vectors.

    Returns:
        The frame coordinates, same shape as ``vectors``.
    """
    if vectors.ndim == 2:
        return torch.einsum("bji,bj->bi", frame, vectors)
    if vectors.ndim == 3:
        return torch.einsum("bji,bjc->bic", frame, vectors)
    return torch.einsum("bji,bnjc->bnic", frame, vectors)


def frame_handedness(frame: torch.Tensor) -> torch.Tensor:
    """``det O`` of orthonormal frames, exactly ``+1`` or ``-1``: ``sign(e1 . (e2 x e3))``.

    Args:
        frame: ``[B, 3, 3]`` orthonormal frames, columns ``e1, e2, e3``.

    Returns:
        ``[B]``, in the frame's dtype (``+1`` where the triple product is 0, which an
        orthonormal frame never has).
    """
    e1, e2, e3 = frame.unbind(-1)
    triple = (e1 * torch.linalg.cross(e2, e3, dim=-1)).sum(-1)
    return torch.where(triple < 0, -1.0, 1.0).to(frame.dtype)


def _true_fallbacks(vectors, positions, node_mask, pseudo: PseudoChannels | None) -> torch.Tensor:
    if pseudo is not None:
        vectors = pseudo.true_vectors(vectors)
    return fallback_vectors(vectors, positions, node_mask)


def _check_true_channel(pseudo: PseudoChannels | None, channel: int, name: str) -> None:
    if pseudo is not None and bool(pseudo.odd_vectors[channel]):
        raise ValueError(f"{name}: vector channel {channel} is a pseudovector; a frame axis needs a true vector")


def _safe_norm(x: torch.Tensor, tiny: float) -> torch.Tensor:
    return (x.square().sum(-1, keepdim=True) + tiny).sqrt()


def _blend(a: torch.Tensor, candidates: torch.Tensor, project, eps: float) -> torch.Tensor:
    for k in range(candidates.shape[-1]):
        c = project(candidates[..., k])
        weight = eps / (a.square().sum(-1, keepdim=True) + eps)
        a = a + weight * c
    return a


def orthonormal_frame(
    u: torch.Tensor,
    v: torch.Tensor,
    gravity: torch.Tensor,
    fallbacks: torch.Tensor | None = None,
    eps: float = 1e-8,
    tiny: float = 1e-12,
) -> torch.Tensor:
    """Eqs. 9-11: Gram-Schmidt with ``e3`` along the gravity axis, guarded.

    Args:
        u: ``[B, 3]`` first candidate (gives ``e1``, Eq. 10).
        v: ``[B, 3]`` second candidate (gives ``e2``, Eq. 11).
        gravity: ``[B, 3]`` gravity direction; ``e3 = -g / |g|``.
        fallbacks: optional ``[B, 3, K]`` equivariant candidates for degenerate
            ``u`` / ``v`` (see the module docstring).
        eps: blend scale (squared length below which fallbacks take over).
        tiny: squared-norm floor of the normalisations and of the hard last resort.

    Returns:
        ``[B, 3, 3]`` frame ``O`` with columns ``e1, e2, e3``. Without a graph (the policy
        call) the C kernel ``native.orthonormal_frame`` computes it where it applies:
        bitwise the same frame (tested).
    """
    if fallbacks is None:
        fallbacks = u.new_zeros(*u.shape, 0)
    if not torch.is_grad_enabled() and native.is_enabled():
        out = native.orthonormal_frame(u, v, gravity, fallbacks, eps, tiny)
        if out is not None:
            return out
    e3 = -gravity / _safe_norm(gravity, tiny)

    def horizontal(x: torch.Tensor) -> torch.Tensor:
        return x - (x * e3).sum(-1, keepdim=True) * e3

    a = _blend(horizontal(u), torch.cat([v.unsqueeze(-1), fallbacks], -1), horizontal, eps)
    world_x = torch.zeros_like(a)
    world_x[..., 0] = 1.0
    a = torch.where(a.square().sum(-1, keepdim=True) > tiny, a, horizontal(world_x))
    e1 = a / _safe_norm(a, tiny)

    def perpendicular(x: torch.Tensor) -> torch.Tensor:
        x = horizontal(x)
        return x - (x * e1).sum(-1, keepdim=True) * e1

    b = perpendicular(_blend(perpendicular(v), fallbacks, perpendicular, eps))  # twice is enough
    b = torch.where(b.square().sum(-1, keepdim=True) > tiny, b, torch.linalg.cross(e3, e1, dim=-1))
    e2 = b / _safe_norm(b, tiny)
    return torch.stack([e1, e2, e3], dim=-1)


def fallback_vectors(vectors: torch.Tensor, positions: torch.Tensor, node_mask: torch.Tensor) -> torch.Tensor:
    """Equivariant fallback candidates: the root's input vectors and the node positions' sum.

    Args:
        vectors: ``[B, N, 3, C]`` world node vectors.
        positions: ``[B, N, 3]`` node positions minus the root's.
        node_mask: ``[B, N]`` real nodes.

    Returns:
        ``[B, 3, C + 1]``.
    """
    pos_sum = (positions * node_mask[..., None].to(positions.dtype)).sum(1)
    return torch.cat([vectors[:, 0], pos_sum.unsqueeze(-1)], dim=-1)


class LocalReferenceFrame(nn.Module):
    """Learned LRF, Eqs. 5-11: a subequivariant GNN predicts ``u`` and ``v`` at the root.

    ``u = z_1^(L) W_u`` and ``v = z_1^(L) W_v`` (Eqs. 7-8, ``W in R^{m x 1}``) from the
    root's output vectors, then ``orthonormal_frame`` (Eqs. 9-11) with the guard of
    the module docstring (fallbacks: the root's input vectors, the sum of node
    positions).

    By default the GNN runs on the packed real nodes (``equievo.modules.packed``) and,
    since only the root's output is read, its layers are root-pruned (layer ``l`` of
    ``L`` updates only the nodes within ``L - l`` edges of the root). ``packed=False``
    runs the padded reference layers; ``prune=False`` the unpruned packed layers. All
    three give the same frame (tested in float64).

    Args:
        in_vectors: input vector channels ``C``.
        in_scalars: input scalar width ``S``.
        vector_channels: GNN vector channels (Table 2: 16).
        scalar_channels: GNN scalar channels (Table 2: 32).
        num_layers: message-passing layers (Table 2: 3).
        hidden: MLP hidden widths of the subequivariant functions.
        basis_vectors: equivariant mixing width inside them.
        eps: guard blend scale of ``orthonormal_frame``.
        packed: run on the packed real nodes (the fast path) instead of the padded grid.
        prune: with ``packed``, compute only what reaches the root.
        pseudo: pseudo channels of the observation (``PseudoChannels``): the GNN and the
            fallbacks read the true channels only (module docstring). ``None``: every
            channel (the paper).
    """

    def __init__(
        self,
        in_vectors: int,
        in_scalars: int,
        vector_channels: int = 16,
        scalar_channels: int = 32,
        num_layers: int = 3,
        hidden: tuple[int, ...] = (32,),
        basis_vectors: int | None = 16,
        eps: float = 1e-8,
        packed: bool = True,
        prune: bool = True,
        pseudo: PseudoChannels | None = None,
    ) -> None:
        super().__init__()
        if pseudo is not None:
            if (pseudo.odd_vectors.numel(), pseudo.odd_scalars.numel()) != (in_vectors, in_scalars):
                raise ValueError(
                    f"LocalReferenceFrame argument 'pseudo': expected parities of {in_scalars} scalars and "
                    f"{in_vectors} vectors, got {pseudo.odd_scalars.numel()} and {pseudo.odd_vectors.numel()}"
                )
            in_vectors, in_scalars = pseudo.num_true_vectors, pseudo.num_true_scalars
        self.pseudo = pseudo
        self.gnn = SubequivariantGNN(
            in_vectors, in_scalars, vector_channels, scalar_channels, num_layers, hidden, basis_vectors
        )
        self.w_u = nn.Parameter(torch.randn(vector_channels, 1) / vector_channels**0.5)
        self.w_v = nn.Parameter(torch.randn(vector_channels, 1) / vector_channels**0.5)
        self.eps = eps
        self.packed = packed
        self.prune = prune

    def predict_candidates(
        self,
        vectors: torch.Tensor,
        scalars: torch.Tensor,
        positions: torch.Tensor,
        gravity: torch.Tensor,
        parent: torch.Tensor,
        node_mask: torch.Tensor,
        graph: PackedGraph | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. 5, 7, 8: ``u, v`` from the root node's output vectors.

        Args:
            vectors: ``[B, N, 3, C]``. scalars: ``[B, N, S]``. positions: ``[B, N, 3]``.
            gravity: ``[B, 3]``. parent: ``[B, N]``. node_mask: ``[B, N]``.
            graph: the batch's ``PackedGraph`` if the caller has built it already.

        Returns:
            ``(u [B, 3], v [B, 3])``.
        """
        root = self.root_vectors(vectors, scalars, positions, gravity, parent, node_mask, graph)
        return (root @ self.w_u).squeeze(-1), (root @ self.w_v).squeeze(-1)

    def root_vectors(self, vectors, scalars, positions, gravity, parent, node_mask, graph=None) -> torch.Tensor:
        """``z_1^(L)``, the root's output vectors ``[B, 3, m]`` (zero for a sample without root).

        Args: as ``predict_candidates``.
        """
        if self.pseudo is not None:
            vectors, scalars = self.pseudo.true_vectors(vectors), self.pseudo.true_scalars(scalars)
        if not self.packed:
            z, _ = self.gnn(vectors, scalars, positions, gravity, parent, node_mask)
            return z[:, 0]
        if graph is None:
            graph = PackedGraph.from_padded(parent, node_mask)
        plan = graph.plan(len(self.gnn.layers), "root" if self.prune else "all")
        rows = plan.input_rows
        z, _ = self.gnn.forward_packed(
            graph.pack(vectors, rows),
            graph.pack(scalars, rows),
            graph.pack(positions, rows),
            graph.per_node(gravity, rows),
            plan,
        )
        return graph.at_roots(z, plan.output_rows)

    def forward(
        self,
        vectors: torch.Tensor,
        scalars: torch.Tensor,
        positions: torch.Tensor,
        gravity: torch.Tensor,
        parent: torch.Tensor,
        node_mask: torch.Tensor,
        goal: torch.Tensor | None = None,
        graph: PackedGraph | None = None,
    ) -> torch.Tensor:
        """Predicts the frame ``O`` (Eq. 6).

        Args:
            vectors: ``[B, N, 3, C]`` world node vectors.
            scalars: ``[B, N, S]`` node scalars.
            positions: ``[B, N, 3]`` node positions.
            gravity: ``[B, 3]``.
            parent: ``[B, N]`` parent rows.
            node_mask: ``[B, N]`` real nodes.
            goal: unused (uniform frame signature).
            graph: the batch's ``PackedGraph`` if the caller has built it already.

        Returns:
            ``[B, 3, 3]`` frame, columns ``e1, e2, e3``.
        """
        u, v = self.predict_candidates(vectors, scalars, positions, gravity, parent, node_mask, graph)
        fallbacks = _true_fallbacks(vectors, positions, node_mask, self.pseudo)
        return orthonormal_frame(u, v, gravity, fallbacks, self.eps)


class GoalFrame(nn.Module):
    """Hand-crafted frame from the goal direction (the Evo+DN ablation, §4.4).

    ``e1`` is the horizontal goal direction; ``e2`` is Eq. 11 applied to the root's
    vector channel ``second_channel`` (by default the linear velocity), then to the
    fallbacks (the root's other input vectors, the sum of node positions), so the
    frame stays reflection-equivariant whenever any of them has a part
    perpendicular to the goal.

    Args:
        second_channel: root vector channel used as ``v``.
        eps: guard blend scale.
        pseudo: pseudo channels (fallbacks from true vectors only); ``None``: all.

    Raises:
        ValueError: ``second_channel`` is a pseudovector channel.
    """

    def __init__(self, second_channel: int = 1, eps: float = 1e-8, pseudo: PseudoChannels | None = None) -> None:
        super().__init__()
        _check_true_channel(pseudo, second_channel, "GoalFrame argument 'second_channel'")
        self.second_channel = second_channel
        self.eps = eps
        self.pseudo = pseudo

    def forward(self, vectors, scalars, positions, gravity, parent, node_mask, goal=None, graph=None):
        """Builds ``O`` from the goal (same signature as ``LocalReferenceFrame``).

        Args:
            vectors: ``[B, N, 3, C]``. scalars: unused. positions: ``[B, N, 3]``.
            gravity: ``[B, 3]``. parent: unused. node_mask: ``[B, N]``.
            goal: ``[B, 3]`` goal minus root position (required). graph: unused.

        Returns:
            ``[B, 3, 3]`` frame.
        """
        if goal is None:
            raise ValueError("GoalFrame needs the goal vector (keys.GOAL, [B, 3]), got None")
        fallbacks = _true_fallbacks(vectors, positions, node_mask, self.pseudo)
        return orthonormal_frame(goal, vectors[:, 0, :, self.second_channel], gravity, fallbacks, self.eps)


class HeadingFrame(nn.Module):
    """Hand-crafted frame from the agent's heading (the Evo+HN ablation, §4.4).

    ``e1`` is the horizontal part of the root's vector channel ``heading_channel``
    (a body-fixed direction of the root: see the factory for the channel chosen
    from the env's layout); ``e2`` is Eq. 11 on channel ``second_channel`` and then
    the fallbacks, as in ``GoalFrame``.

    Args:
        heading_channel: root vector channel giving the heading.
        second_channel: root vector channel used as ``v``.
        eps: guard blend scale.
        pseudo: pseudo channels (fallbacks from true vectors only); ``None``: all.

    Raises:
        ValueError: ``heading_channel`` or ``second_channel`` is a pseudovector channel.
    """

    def __init__(
        self, heading_channel: int, second_channel: int = 1, eps: float = 1e-8, pseudo: PseudoChannels | None = None
    ) -> None:
        super().__init__()
        _check_true_channel(pseudo, heading_channel, "HeadingFrame argument 'heading_channel'")
        _check_true_channel(pseudo, second_channel, "HeadingFrame argument 'second_channel'")
        self.heading_channel = heading_channel
        self.second_channel = second_channel
        self.eps = eps
        self.pseudo = pseudo

    def forward(self, vectors, scalars, positions, gravity, parent, node_mask, goal=None, graph=None):
        """Builds ``O`` from the heading (same signature as ``LocalReferenceFrame``).

        Args:
            vectors: ``[B, N, 3, C]``. scalars: unused. positions: ``[B, N, 3]``.
            gravity: ``[B, 3]``. parent: unused. node_mask: ``[B, N]``. goal: unused. graph: unused.

        Returns:
            ``[B, 3, 3]`` frame.
        """
        root = vectors[:, 0]
        fallbacks = _true_fallbacks(vectors, positions, node_mask, self.pseudo)
        return orthonormal_frame(
            root[..., self.heading_channel], root[..., self.second_channel], gravity, fallbacks, self.eps
        )


class IdentityFrame(nn.Module):
    """No frame: ``O = I``, world vectors are used as plain scalars (X and EvoX baselines)."""

    def forward(self, vectors, scalars, positions, gravity, parent, node_mask, goal=None, graph=None):
        """Returns the identity frame (same signature as ``LocalReferenceFrame``).

        Args:
            vectors: ``[B, N, 3, C]`` (gives batch size, dtype, device); others unused.
            scalars: unused. positions: unused. gravity: unused. parent: unused.
            node_mask: unused. goal: unused. graph: unused.

        Returns:
            ``[B, 3, 3]`` identity matrices.
        """
        eye = torch.eye(3, dtype=vectors.dtype, device=vectors.device)
        return eye.expand(vectors.shape[0], 3, 3)
