"""The content-keyed graph cache of the actor's calls without a graph (``equievo.modules.graph_cache``).

A hit must return exactly what ``PackedGraph.from_padded`` builds for the same body; a
changed body (even written into the same tensors) must miss; the cache is bounded; and
the actor's outputs with the cache equal those without it, bitwise, in float64.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from module_helpers import N, build_actor, deterministic_outputs, padded_graph

from equievo import keys
from equievo.modules.graph_cache import GraphCache
from equievo.modules.packed import PackedGraph
from equievo.testing import assert_invariant, random_og3_element


def _body(seed, batch=5, real=6):
    td = padded_graph(batch, real, N, seed=seed)
    return td.get(keys.PARENT), td.get(keys.NODE_MASK)


def _assert_same_graph(a: PackedGraph, b: PackedGraph) -> None:
    for field in dataclasses.fields(PackedGraph):
        if field.name == "_plans":
            continue
        x, y = getattr(a, field.name), getattr(b, field.name)
        assert torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y, field.name


def test_a_hit_returns_the_graph_from_padded_builds():
    cache = GraphCache(2)
    parent, mask = _body(0)
    first = cache.graph(parent, mask)
    again = cache.graph(parent.clone(), mask.clone())  # equal content, other tensors
    assert again is first and (cache.hits, cache.misses) == (1, 1)
    _assert_same_graph(first, PackedGraph.from_padded(parent, mask))


def test_a_changed_body_misses_even_in_the_same_tensors():
    cache = GraphCache(2)
    parent, mask = _body(0)
    first = cache.graph(parent, mask)
    # another body written into the same storage (as an env's buffers are): the key was copied
    other_parent, other_mask = _body(1)
    assert not torch.equal(other_parent, parent)
    parent.copy_(other_parent)
    mask.copy_(other_mask)
    second = cache.graph(parent, mask)
    assert second is not first and cache.misses == 2
    _assert_same_graph(second, PackedGraph.from_padded(other_parent, other_mask))


def test_one_changed_entry_misses():
    cache = GraphCache(2)
    parent, mask = _body(0)
    cache.graph(parent, mask)
    real_child = int((mask[0] & (parent[0] >= 0)).nonzero()[-1])
    moved = parent.clone()
    moved[0, real_child] = 0  # re-hang one node under the root
    assert not torch.equal(moved, parent)
    graph = cache.graph(moved, mask)
    assert cache.misses == 2
    _assert_same_graph(graph, PackedGraph.from_padded(moved, mask))
    narrower = cache.graph(parent[:, : N - 1], mask[:, : N - 1])  # other shape: never the same key
    assert cache.misses == 3 and narrower.num_nodes == N - 1


def test_the_cache_is_bounded_and_least_recently_used_goes_first():
    cache = GraphCache(2)
    bodies = [_body(seed) for seed in range(3)]
    graphs = [cache.graph(*body) for body in bodies[:2]]
    assert cache.graph(*bodies[0]) is graphs[0]  # body 0 used last: body 1 is evicted next
    cache.graph(*bodies[2])
    assert len(cache) == 2
    assert cache.graph(*bodies[0]) is graphs[0]
    assert cache.graph(*bodies[1]) is not graphs[1]
    none = GraphCache(0)
    assert none.graph(*bodies[0]) is not none.graph(*bodies[0]) and len(none) == 0
    with pytest.raises(ValueError, match="'size': expected >= 0, got -1"):
        GraphCache(-1)


def test_plans_are_built_once_per_graph():
    graph = PackedGraph.from_padded(*_body(0))
    assert graph.plan(3, "root") is graph.plan(3, "root")
    assert graph.plan(3, "all") is not graph.plan(2, "all")
    with pytest.raises(ValueError, match="read expected 'all' or 'root', got 'leaves'"):
        graph.plan(3, "leaves")


@pytest.mark.parametrize("method", ["equievo", "evo", "plain"])
def test_actor_outputs_with_the_cache_equal_those_without(method):
    cached, fresh = build_actor(method), build_actor(method, graph_cache=0)
    bodies = [padded_graph(7, 6, N, seed=seed) for seed in (0, 0, 1, 0, 1, 1)]  # hits and misses
    for td in bodies:
        with torch.no_grad():
            a, b = deterministic_outputs(cached)(td), deterministic_outputs(fresh)(td)
        for x, y in zip(a, b, strict=True):
            assert torch.equal(x, y)
    assert cached.networks.graph_cache.hits >= 3
    assert fresh.networks.graph_cache.hits == 0 and len(fresh.networks.graph_cache) == 0


def test_calls_with_a_graph_do_not_use_the_cache():
    actor = build_actor("equievo")
    td = padded_graph(4, 6, N, seed=0)
    for _ in range(2):
        actor.get_dist(td.clone())
    assert (actor.networks.graph_cache.hits, actor.networks.graph_cache.misses) == (0, 0)


def test_invariance_holds_on_cached_graphs():
    actor = build_actor("equievo")
    td = padded_graph(6, 6, N, seed=3)
    deterministic_outputs(actor)(td)  # the body's graphs (one per head's sub-batch) are cached
    cache = actor.networks.graph_cache
    hits, misses = cache.hits, cache.misses
    rot, _ = random_og3_element(torch.Generator().manual_seed(1), torch.float64, reflect=True)
    assert_invariant(deterministic_outputs(actor), td, rot)
    assert cache.misses == misses and cache.hits == hits + 2 * misses  # both calls ran on cached graphs
