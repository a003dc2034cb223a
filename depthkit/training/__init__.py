"""Training EDNet and the Ma et al. baseline: losses, augmentation, data, the trainer, DDP.

`from depthkit.training.trainer import train` is the Python API; `depthkit train CONFIG.yaml`
(or `python -m depthkit.training CONFIG.yaml`, also under `torchrun`) the command line.
"""
