"""`python -m depthkit.training CONFIG.yaml [--resume]`: the train command without the depthkit group (for torchrun)."""
from depthkit.cli.train import train_command

if __name__ == "__main__":  # pragma: no cover
    train_command(prog_name="python -m depthkit.training")
