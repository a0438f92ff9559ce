"""Simulated eye-in-hand tasks on robosuite, scripted experts, demo generation and evaluation."""
