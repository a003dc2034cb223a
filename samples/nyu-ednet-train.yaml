# Training config of the shipped model samples/models/ednet32-nyu-small.pt (CPU, one thread, <= 55 min).
# Run from the repository root:  depthkit train samples/nyu-ednet-train.yaml
# The runs beside it in benchmarks/ednet.md (lower validation scores, so not shipped):
#   --set alpha=100 --out runs/ednet32-rel-a100                          (the paper's edge weight)
#   --set "model={name: ednet, variant: 32, phi: 0, base_width: 16, in_channels: 5, residual: true}" --out runs/ednet32-a1
#                                                                         (absolute depth: / 10 m instead of / median)
data: ../shared/data/nyu_depth_v2_train   # 1048 frames, 4 training scenes, 320x240 (research use only)
protocol: none                            # keep 320x240: the augmentation crops 304x228 itself
val_fraction: 0.2                         # holds out the last scene (office_0011, 243 frames)
val_limit: 60
out_dir: runs/ednet32-rel-a1
model:
  name: ednet
  variant: 32
  phi: 0
  base_width: 16
  in_channels: 5          # RGB + sparse + linear-interpolation prior
  residual: true          # predict a correction to the prior
  normalisation: {depth_scale: median}   # depths / the frame's median sample: relative depth, scale-equivariant
loss: edge_l1
alpha: 1                  # edge weight; 1 = plain L1. Chosen over 100 on validation MAE (model card)
edges: {segment: felzenszwalb, edge: canny}
samples: 200
crop: [304, 228]
optimizer: adam
lr: 0.0003                # 1e-3 makes the x10-gain residual head oscillate (see the model card)
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 40
max_minutes: 55
seed: 0
device: cpu
threads: 1
