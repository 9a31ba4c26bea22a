"""Grasp geometry shared by training, export and the service (numpy + OpenCV only, no torch)."""
