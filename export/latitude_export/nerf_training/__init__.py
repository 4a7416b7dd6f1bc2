"""Training Mega-NeRF cells on the CPU: ray tables, upstream cell assignment, the per-cell
training loop with resumable checkpoints, and the training report."""
