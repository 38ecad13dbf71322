"""Trainers (PyTorch): Tanh MLPs for the SCA boundary and the JSDF; export to numpy models."""
