"""Navigation tasks: the goal process, the navigation task base, Ant and Humanoid Navigation."""
