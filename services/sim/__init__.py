"""Simulation: MuJoCo scenes, camera rigs, trajectories, rendering, ground truth and recording."""
