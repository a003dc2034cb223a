# The Ma & Karaman baseline (ResNet-18 + DeConv3, RGB + sparse, from scratch: no ImageNet weights here),
# trained like samples/nyu-ednet-train.yaml (same data, split, samples, crop, optimiser, budget).
data: ../shared/data/nyu_depth_v2_train
protocol: none
val_fraction: 0.2
val_limit: 60
out_dir: runs/ma18-small
model: {name: ma, layers: 18, in_channels: 4}
loss: l1
edges: null
samples: 200
crop: [304, 228]
optimizer: adam
lr: 0.001
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 40
max_minutes: 35
seed: 0
device: cpu
threads: 1
