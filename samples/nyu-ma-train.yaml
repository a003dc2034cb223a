# The Ma & Karaman baseline (ResNet-18 + DeConv3, from scratch: no ImageNet weights here) of the issue-14 ablation,
# trained exactly like samples/nyu-ednet-train.yaml (same prior, confidence blend, loss, data, split, draws, patches,
# samples, optimiser and seed) so that only the architecture differs. The ablation ran 8 epochs of each
# (--set epochs=8; Ma takes ~4x EDNet's time per step, ~46 min for 8 epochs on the shared CPU) and alpha 1 / 100:
#   depthkit train samples/nyu-ma-train.yaml --set epochs=8 --set alpha=100 --set out_dir=runs/ablation/ma18-a100
data: ../shared/data/nyu_depth_v2_train
protocol: none
val_fraction: 0.2
val_limit: 60
out_dir: runs/ablation/ma18-a1
model:
  name: ma
  layers: 18
  in_channels: 5
  residual: true
  confidence: true
  prior:
    - {stage: segment, plugin: felzenszwalb}
    - {stage: predict, plugin: guided, params: {use: labels}}
  normalisation: {depth_scale: median}
loss: edge_l1
alpha: 1
edges: {segment: felzenszwalb, edge: canny}
samples: [50, 500]
samples_dist: log
val_samples: 200
prior_draws: 4
prior_cache: runs/prior_cache
edge_cache: runs/edge_cache
crop: [304, 228]
patch: [160, 128]
optimizer: adam
lr: 0.001
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 8
max_minutes: 60
seed: 0
device: cpu
threads: 1
