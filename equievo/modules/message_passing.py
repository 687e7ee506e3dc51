"""Subequivariant message passing over the morphology tree (paper App. C, Eqs. 41-45).

The graph is the morphology tree with every edge used in both directions. Messages
are computed for all ``B * N`` rows at once: row ``i``'s "down" edge carries the
message ``parent(i) -> i`` and its "up" edge the message ``i -> parent(i)``; both go
through the same subequivariant function ``phi_g`` in one call, and up messages are
summed into the parents with ``index_add_`` (``equievo.modules.graph``). Padding rows
and the root's missing parent edge are masked before aggregation and every output row
of padding is zeroed, so padding never reaches a real node.
"""

from __future__ import annotations

import torch
from torch import nn

from equievo.modules.graph import edge_mask, gather_parent, sum_into_parents
from equievo.modules.subequivariant import SubequivariantFunction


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
        self, z: torch.Tensor, h: torch.Tensor, p: torch.Tensor, parent: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eqs. 41-42 for the down (parent -> i) and up (i -> parent) edge of every row.

        Args:
            z: ``[B, N, 3, m]`` node vectors.
            h: ``[B, N, d]`` node scalars.
            p: ``[B, N, 3]`` node positions.
            parent: ``[B, N]`` parent rows.

        Returns:
            ``(z_ij [2, B, N, 3, 2m + 1], h_ij [2, B, N, 2d + 1])``; index 0 is the down
            edge (receiver ``i``, sender its parent), 1 the up edge (receiver the parent).
        """
        z_par, h_par, p_par = gather_parent(z, parent), gather_parent(h, parent), gather_parent(p, parent)
        rel = (p_par - p).unsqueeze(-1)  # p_j - p_i for the down edge
        dist = rel.square().sum(dim=-2).clamp_min(1e-12).sqrt()
        z_down = torch.cat([rel, z, z_par], dim=-1)
        z_up = torch.cat([-rel, z_par, z], dim=-1)
        h_down = torch.cat([dist, h, h_par], dim=-1)
        h_up = torch.cat([dist, h_par, h], dim=-1)
        return torch.stack([z_down, z_up]), torch.stack([h_down, h_up])

    def messages(
        self, z_ij: torch.Tensor, h_ij: torch.Tensor, g: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 43: ``(m_ij, m_ij scalar) = phi_g(z_ij, h_ij)``.

        Args:
            z_ij: ``[2, B, N, 3, 2m + 1]`` edge vectors.
            h_ij: ``[2, B, N, 2d + 1]`` edge scalars.
            g: ``[B, 3]`` gravity.

        Returns:
            ``([2, B, N, 3, m], [2, B, N, d])`` messages.
        """
        return self.phi(z_ij, h_ij, g[None, :, None, :])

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
        dtype = m_vec.dtype
        vec = m_vec[0] * emask[..., None, None].to(dtype) + sum_into_parents(m_vec[1], parent, emask)
        sca = m_sca[0] * emask[..., None].to(dtype) + sum_into_parents(m_sca[1], parent, emask)
        return vec, sca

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
        z_ij, h_ij = self.edge_features(z, h, p, parent)
        m_vec, m_sca = self.messages(z_ij, h_ij, g)
        m_vec, m_sca = self.aggregate(m_vec, m_sca, parent, node_mask)
        return self.update(z, h, m_vec, m_sca, g, node_mask)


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
