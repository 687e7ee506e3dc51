"""Ants Sumo: the two-agent env, its arena, outcome, observation and specs."""
