"""Pipelines a robot runs: correspondences or images in, velocities out."""
