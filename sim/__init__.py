"""Simulation: dynamics, scenarios, expert and local controllers, metrics and batched rollouts."""
