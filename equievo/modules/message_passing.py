"""Subequivariant message passing over the morphology tree (paper App. C, Eqs. 41-45).

The graph is the morphology tree with every edge used in both directions. Messages
are computed for all ``B * N`` rows at once: row ``i``'s "down" edge carries the
message ``parent(i) -> i`` and its "up" edge the message ``i -> parent(i)``; both go
through the same subequivariant function ``phi_g`` in one call, and up messages are
summed into the parents with one batched product (``equievo.modules.graph``). Padding rows
and the root's missing parent edge are masked before aggregation and every output row
of padding is zeroed, so padding never reaches a real node.

That padded ``forward`` is the reference. The fast path, ``forward_packed``, runs the
same equations on the real nodes only (``equievo.modules.packed``): one message per
directed edge ``sender -> receiver``, with edge vectors ``[p_s - p_r, z_r, z_s]`` and
scalars ``[|p_s - p_r|, h_r, h_s]`` (the padded down edge has the parent as sender,
the up edge the child), summed into the receivers with ``index_add``; a layer's plan
may update only some of its input nodes (root pruning).
"""

from __future__ import annotations

import torch
from torch import nn

from equievo.modules.graph import edge_mask, gather_parent, sum_into_parents
from equievo.modules.packed import GraphLevel, GraphPlan, sum_messages
from equievo.modules.subequivariant import SubequivariantFunction, apply_basis


class SubequivariantMessagePassing(nn.Module):
    """One layer of Eqs. 41-45 with a residual update.

    Args:
        vector_channels: ``m``, vector channels of ``z_i``.
        scalar_channels: ``d``, width of ``h_i``.
        hidden: hidden widths of the MLPs inside ``phi_g`` and ``psi_g``.
        basis_vectors: equivariant mixing width inside ``phi_g`` / ``psi_g`` (see
            ``SubequivariantFunction``); ``None`` is Eq. 2 verbatim.
        activation: activation class.
    """

    def __init__(
        self,
        vector_channels: int = 16,
        scalar_channels: int = 32,
        hidden: tuple[int, ...] = (32,),
        basis_vectors: int | None = 16,
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        m, d = vector_channels, scalar_channels
        self.vector_channels, self.scalar_channels = m, d
        self.phi = SubequivariantFunction(2 * m + 1, 2 * d + 1, m, d, hidden, basis_vectors, activation)
        self.psi = SubequivariantFunction(2 * m, 2 * d, m, d, hidden, basis_vectors, activation)

    def edge_features(
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, g: torch.Tensor, parent: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. 41-42 for the down (parent -> i) and up (i -> parent) edge of every row.

        The edge vectors ``[p_j - p_i, z_i, z_j, g]`` enter ``phi_g`` only through its
        linear mixing ``W`` (see ``SubequivariantFunction``), so the edge basis is
        assembled from per-node products ``z W_i``, ``z W_j`` (gathered once per
        edge) instead of concatenating ``2m + 2`` vectors per edge: the same numbers,
        fewer copies. With ``basis_vectors=None`` the edge vectors are built as is.

        Args:
            z: ``[B, N, 3, m]`` node vectors.
            h: ``[B, N, d]`` node scalars.
            p: ``[B, N, 3]`` node positions.
            g: ``[B, 3]`` gravity.
            parent: ``[B, N]`` parent rows.

        Returns:
            ``(basis or z_ij [2, B, N, 3, k], h_ij [2, B, N, 2d + 1])``; index 0 is the
            down edge (receiver ``i``, sender its parent), 1 the up edge.
        """
        m = self.vector_channels
        h_par, p_par = gather_parent(h, parent), gather_parent(p, parent)
        rel = (p_par - p).unsqueeze(-1)  # p_j - p_i for the down edge
        dist = rel.square().sum(dim=-2).clamp_min(1e-12).sqrt()
        h_ij = torch.stack([torch.cat([dist, h, h_par], dim=-1), torch.cat([dist, h_par, h], dim=-1)])
        mix = self.phi.mix
        if mix is None:
            z_par = gather_parent(z, parent)
            z_ij = torch.stack([torch.cat([rel, z, z_par], dim=-1), torch.cat([-rel, z_par, z], dim=-1)])
            return self.phi.basis(z_ij, g[None, :, None, :]), h_ij
        k = mix.shape[-1]
        w_rel, w_i, w_j, w_g = mix.split([1, m, m, 1])
        own = z @ torch.cat([w_i, w_j], dim=-1)  # [B, N, 3, 2k]: z W_i | z W_j
        as_i, as_j = own.split([k, k], dim=-1)
        par_i, par_j = gather_parent(own, parent).split([k, k], dim=-1)
        rel_w = rel * w_rel
        g_w = (g.unsqueeze(-1) * w_g)[:, None]  # [B, 1, 3, k]
        shared = as_i + par_j + g_w  # down: receiver i, sender its parent
        return torch.stack([shared + rel_w, par_i + as_j + g_w - rel_w]), h_ij

    def messages(self, basis: torch.Tensor, h_ij: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 43: ``(m_ij, m_ij scalar) = phi_g(z_ij, h_ij)``.

        Args:
            basis: ``[2, B, N, 3, k]`` edge basis ``[z_ij, g] W``.
            h_ij: ``[2, B, N, 2d + 1]`` edge scalars.

        Returns:
            ``([2, B, N, 3, m], [2, B, N, d])`` messages.
        """
        return self.phi.from_basis(basis, h_ij)

    def aggregate(
        self,
        m_vec: torch.Tensor,
        m_sca: torch.Tensor,
        parent: torch.Tensor,
        node_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 44: sum of the messages over each node's neighbours.

        Args:
            m_vec: ``[2, B, N, 3, m]`` vector messages (down, up).
            m_sca: ``[2, B, N, d]`` scalar messages.
            parent: ``[B, N]`` parent rows.
            node_mask: ``[B, N]`` real nodes.

        Returns:
            ``([B, N, 3, m], [B, N, d])`` aggregated messages, zero on padding.
        """
        emask = edge_mask(parent, node_mask)
        m = m_vec.shape[-1]
        flat = torch.cat([m_vec.flatten(-2), m_sca], dim=-1) * emask[..., None].to(m_vec.dtype)
        total = flat[0] + sum_into_parents(flat[1], parent, emask)
        vec, sca = total.split([3 * m, m_sca.shape[-1]], dim=-1)
        return vec.unflatten(-1, (3, m)), sca

    def update(
        self,
        z: torch.Tensor,
        h: torch.Tensor,
        m_vec: torch.Tensor,
        m_sca: torch.Tensor,
        g: torch.Tensor,
        node_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 45: residual update ``(z, h) + psi_g([m_i, z_i], [m_i, h_i])``.

        Args:
            z: ``[B, N, 3, m]`` node vectors.
            h: ``[B, N, d]`` node scalars.
            m_vec: ``[B, N, 3, m]`` aggregated vector messages.
            m_sca: ``[B, N, d]`` aggregated scalar messages.
            g: ``[B, 3]`` gravity.
            node_mask: ``[B, N]`` real nodes.

        Returns:
            ``(z', h')``, zero on padding rows.
        """
        dz, dh = self.psi(torch.cat([m_vec, z], dim=-1), torch.cat([m_sca, h], dim=-1), g[:, None, :])
        mask = node_mask.to(z.dtype)
        return (z + dz) * mask[..., None, None], (h + dh) * mask[..., None]

    def forward(
        self,
        z: torch.Tensor,
        h: torch.Tensor,
        p: torch.Tensor,
        g: torch.Tensor,
        parent: torch.Tensor,
        node_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One message-passing step, Eqs. 41-45.

        Args:
            z: ``[B, N, 3, m]`` node vectors (world frame).
            h: ``[B, N, d]`` node scalars.
            p: ``[B, N, 3]`` node positions (minus the root's).
            g: ``[B, 3]`` gravity.
            parent: ``[B, N]`` int64 parent rows, ``-1`` for root and padding.
            node_mask: ``[B, N]`` bool real nodes.

        Returns:
            ``(z [B, N, 3, m], h [B, N, d])`` after the layer.
        """
        basis, h_ij = self.edge_features(z, h, p, g, parent)
        m_vec, m_sca = self.messages(basis, h_ij)
        m_vec, m_sca = self.aggregate(m_vec, m_sca, parent, node_mask)
        return self.update(z, h, m_vec, m_sca, g, node_mask)

    def packed_edge_features(
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, g: torch.Tensor, level: GraphLevel
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. 41-42 on packed nodes, one row per directed edge of ``level``.

        As in ``edge_features``, the basis ``[p_s - p_r, z_r, z_s, g] W`` is assembled
        from per-node products ``z W_r + g W_g`` and ``z W_s``, gathered per edge.

        Args:
            z: ``[R, 3, m]`` node vectors. h: ``[R, d]`` node scalars.
            p: ``[R, 3]`` node positions. g: ``[R, 3]`` each node's gravity.
            level: the layer's plan (rows index these ``R`` input nodes).

        Returns:
            ``(basis or z_ij [E, 3, k], h_ij [E, 2d + 1])``.
        """
        m = self.vector_channels
        send, recv = level.senders, level.receiver_inputs
        rel = (p.index_select(0, send) - p.index_select(0, recv)).unsqueeze(-1)
        dist = rel.square().sum(dim=-2).clamp_min(1e-12).sqrt()
        h_ij = torch.cat([dist, h.index_select(0, recv), h.index_select(0, send)], dim=-1)
        mix = self.phi.mix
        if mix is None:
            z_ij = torch.cat([rel, z.index_select(0, recv), z.index_select(0, send)], dim=-1)
            return self.phi.basis(z_ij, g.index_select(0, recv)), h_ij
        w_rel, w_r, w_s, w_g = mix.split([1, m, m, 1])
        as_receiver = z @ w_r + g.unsqueeze(-1) * w_g
        as_sender = z @ w_s
        basis = as_receiver.index_select(0, recv) + as_sender.index_select(0, send) + rel * w_rel
        return basis, h_ij

    def packed_messages(
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, g: torch.Tensor, level: GraphLevel
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. 41-43 on packed nodes: ``phi_g(z_ij, h_ij)`` for every edge of ``level``.

        Every per-edge quantity that is linear in the node features is computed per
        node and gathered: the basis ``[p_s - p_r, z_r, z_s, g] W`` from ``z W_r + g W_g``
        and ``z W_s``, and the first MLP layer's scalar part
        ``[|p_s - p_r|, h_r, h_s] A^T + b`` from ``h A_r^T + b`` and ``h A_s^T`` (plus
        the distance column). Each side's node terms and positions are gathered in one
        ``index_select``; only the Gram matrix and the rest of the MLP run per edge.
        With ``basis_vectors=None`` the edge vectors are concatenated as is.

        Args:
            z: ``[R, 3, m]`` node vectors. h: ``[R, d]`` node scalars.
            p: ``[R, 3]`` node positions. g: ``[R, 3]`` each node's gravity.
            level: the layer's plan (rows index these ``R`` input nodes).

        Returns:
            ``(m_ij [E, 3, m], m_ij scalar [E, d])``.
        """
        mix = self.phi.mix
        if mix is None:
            return self.messages(*self.packed_edge_features(z, h, p, g, level))
        m, d = self.vector_channels, self.scalar_channels
        k = mix.shape[-1]
        w_rel, w_r, w_s, w_g = mix.split([1, m, m, 1])
        weight, bias = self.phi.scalar_weight()
        a_dist, a_r, a_s = weight.split([1, d, d], dim=1)
        hidden = weight.shape[0]
        receiver = torch.cat(
            [(z @ w_r + g.unsqueeze(-1) * w_g).flatten(-2), nn.functional.linear(h, a_r, bias)], dim=-1
        ).index_select(0, level.receiver_inputs)
        sender = torch.cat([(z @ w_s).flatten(-2), nn.functional.linear(h, a_s)], dim=-1)
        # both sides' node terms summed per edge before the split: one add and one split
        # (whose backward is a concatenation) per layer instead of two each, same sums
        edge_vec, edge_sca = (receiver + sender.index_select(0, level.senders)).split([3 * k, hidden], dim=-1)
        rel = (p.index_select(0, level.senders) - p.index_select(0, level.receiver_inputs)).unsqueeze(-1)
        dist = rel.square().sum(dim=-2).clamp_min(1e-12).sqrt()
        basis = edge_vec.unflatten(-1, (3, k)) + rel * w_rel
        coeff, scalars = self.phi.coefficients(basis, edge_sca + dist * a_dist.squeeze(-1))
        return apply_basis(basis, coeff), scalars

    def packed_update(
        self, z: torch.Tensor, h: torch.Tensor, m_vec: torch.Tensor, m_sca: torch.Tensor, g: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 45 on packed nodes: ``(z, h) + psi_g([m_i, z_i], [m_i, h_i])``.

        ``psi_g``'s inputs enter it linearly first (the mixing ``W`` and the first
        MLP layer), so each block is multiplied separately instead of concatenating.

        Args:
            z: ``[R, 3, m]``. h: ``[R, d]``. m_vec: ``[R, 3, m]``. m_sca: ``[R, d]``.
            g: ``[R, 3]``.

        Returns:
            ``(z' [R, 3, m], h' [R, d])``.
        """
        psi = self.psi
        if psi.mix is None:
            dz, dh = psi(torch.cat([m_vec, z], dim=-1), torch.cat([m_sca, h], dim=-1), g)
            return z + dz, h + dh
        m, d = self.vector_channels, self.scalar_channels
        w_m, w_z, w_g = psi.mix.split([m, m, 1])
        weight, bias = psi.scalar_weight()
        a_m, a_h = weight.split([d, d], dim=1)
        basis = m_vec @ w_m + z @ w_z + g.unsqueeze(-1) * w_g
        scalar_part = nn.functional.linear(m_sca, a_m, bias) + nn.functional.linear(h, a_h)
        coeff, dh = psi.coefficients(basis, scalar_part)
        return z + apply_basis(basis, coeff), h + dh

    def forward_packed(
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, g: torch.Tensor, level: GraphLevel
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One layer on packed nodes (Eqs. 41-45), updating the rows ``level`` keeps.

        Args:
            z: ``[R, 3, m]`` node vectors. h: ``[R, d]`` node scalars.
            p: ``[R, 3]`` positions. g: ``[R, 3]`` each node's gravity.
            level: the layer's plan.

        Returns:
            ``(z' [R_out, 3, m], h' [R_out, d], p [R_out, 3], g [R_out, 3])`` for the
            kept rows (positions and gravity passed through for the next layer).
        """
        m_vec, m_sca = self.packed_messages(z, h, p, g, level)
        # summed separately: no [E, 3m + d] concatenation (nor its split) per layer, same sums
        m_vec, m_sca = sum_messages(m_vec, level), sum_messages(m_sca, level)
        z, h, p, g = level.kept(z), level.kept(h), level.kept(p), level.kept(g)
        z, h = self.packed_update(z, h, m_vec, m_sca, g)
        return z, h, p, g


class SubequivariantGNN(nn.Module):
    """An input embedding (Eq. 2 per node) followed by ``L`` layers of Eqs. 41-45.

    Defaults follow Table 2: 16 vector channels, 32 scalar channels, 3 layers.

    Args:
        in_vectors: vector channels ``C`` of the input node vectors.
        in_scalars: width ``S`` of the input node scalars.
        vector_channels: hidden vector channels ``m``.
        scalar_channels: hidden scalar channels ``d``.
        num_layers: ``L``.
        hidden: MLP hidden widths inside every subequivariant function.
        basis_vectors: equivariant mixing width (see ``SubequivariantFunction``).
        activation: activation class.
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
        activation: type[nn.Module] = nn.SiLU,
    ) -> None:
        super().__init__()
        self.embed = SubequivariantFunction(
            in_vectors, in_scalars, vector_channels, scalar_channels, hidden, None, activation
        )
        self.layers = nn.ModuleList(
            SubequivariantMessagePassing(vector_channels, scalar_channels, hidden, basis_vectors, activation)
            for _ in range(num_layers)
        )

    def forward(
        self,
        z: torch.Tensor,
        h: torch.Tensor,
        p: torch.Tensor,
        g: torch.Tensor,
        parent: torch.Tensor,
        node_mask: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Embeds the nodes and runs the ``L`` layers.

        Args:
            z: ``[B, N, 3, C]`` input node vectors.
            h: ``[B, N, S]`` input node scalars.
            p: ``[B, N, 3]`` node positions.
            g: ``[B, 3]`` gravity.
            parent: ``[B, N]`` parent rows.
            node_mask: ``[B, N]`` real nodes.

        Returns:
            ``(z^(L) [B, N, 3, m], h^(L) [B, N, d])``, zero on padding.
        """
        mask = node_mask.to(z.dtype)
        z, h = self.embed(z, h, g[:, None, :])
        z, h = z * mask[..., None, None], h * mask[..., None]
        for layer in self.layers:
            z, h = layer(z, h, p, g, parent, node_mask)
        return z, h

    def forward_packed(
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, g: torch.Tensor, plan: GraphPlan
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Embeds the plan's input nodes and runs the ``L`` layers on packed nodes.

        Args:
            z: ``[R_0, 3, C]`` input vectors of ``plan.input_rows``.
            h: ``[R_0, S]`` their scalars. p: ``[R_0, 3]`` their positions.
            g: ``[R_0, 3]`` their samples' gravity.
            plan: ``L`` levels (``PackedGraph.plan``).

        Returns:
            ``(z^(L) [R_L, 3, m], h^(L) [R_L, d])`` for ``plan.output_rows``.
        """
        if len(plan.levels) != len(self.layers):
            raise ValueError(f"SubequivariantGNN: plan has {len(plan.levels)} levels, expected {len(self.layers)}")
        z, h = self.embed(z, h, g)
        for layer, level in zip(self.layers, plan.levels, strict=True):
            z, h, p, g = layer.forward_packed(z, h, p, g, level)
        return z, h
