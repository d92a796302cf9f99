"""Data flow: nuScenes-format files -> sweeps -> BEV + targets (cache) -> batches."""
