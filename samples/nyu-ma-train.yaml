# The Ma & Karaman baseline (ResNet-18 + DeConv3, from scratch: no ImageNet weights here), trained exactly like
# samples/nyu-ednet-train.yaml (same input channels, residual prior, loss, data, split, samples, crop, optimiser,
# epochs and budget) so that only the architecture differs; alpha = 100 as in the EDNet alpha = 100 run.
data: ../shared/data/nyu_depth_v2_train
protocol: none
val_fraction: 0.2
val_limit: 60
out_dir: runs/ma18-a100
model: {name: ma, layers: 18, in_channels: 5, residual: true}
loss: edge_l1
alpha: 100
edges: {segment: felzenszwalb, edge: canny}
samples: 200
crop: [304, 228]
optimizer: adam
lr: 0.0003
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 40
max_minutes: 55
seed: 0
device: cpu
threads: 1
