"""The task envs: the batched scene env base, the morphology task base, the navigation tasks and Ants Sumo."""
