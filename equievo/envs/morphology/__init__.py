"""The body as data (torch only): the morphology tree, the design operations, the presets, the graph observation."""
