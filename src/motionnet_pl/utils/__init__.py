"""Small helpers shared by the Hydra apps: config handling and experiment tracking."""
