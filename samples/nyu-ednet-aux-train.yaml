# Issue 14 probe (benchmarks/ednet_diagnosis.md, section 5): samples/nyu-ednet-train.yaml with the other weight-free
# predictions as extra inputs and a per-pixel blend head. It did not beat the guided prior on validation; nothing
# trained from it is shipped. depthkit train samples/nyu-ednet-aux-train.yaml --set out_dir=runs/aux/p1-blend
# Same data, split, prior cache, loss and optimiser as samples/nyu-ednet-train.yaml (the cache is shared).
data: ../shared/data/nyu_depth_v2_train   # 1048 frames, 4 training scenes, 320x240 (research use only)
protocol: none                            # keep 320x240: the augmentation crops 304x228 itself
val_fraction: 0.2                         # holds out the last scene (office_0011, 243 frames)
val_limit: 60
out_dir: runs/ednet32-aux-blend
model:
  name: ednet
  variant: 32
  phi: 0
  base_width: 16
  in_channels: 5          # RGB + sparse + the prior
  residual: true          # predict a correction to the prior
  confidence: false
  aux_inputs: [linear, nearest, distance]   # computed from the samples: linear and nearest fills (m), distance / spacing
  head: blend             # output = softmax blend of {prior, linear, nearest} per pixel + correction (starts at ~the prior)
  prior:                  # the weight-free stages whose output is the fifth channel (checked at inference)
    - {stage: segment, plugin: felzenszwalb}
    - {stage: predict, plugin: guided, params: {use: labels}}
  normalisation: {depth_scale: median}   # depths / the frame's median sample: relative depth, scale-equivariant
loss: edge_l1
alpha: 1                  # edge weight; 1 = plain L1
edges: {segment: felzenszwalb, edge: canny}
samples: [50, 500]        # sample counts mixed per draw, log-uniform
samples_dist: log
val_samples: 200
prior_draws: 4            # K cached (geometry, samples, prior) draws per training frame
prior_cache: runs/prior_cache
edge_cache: runs/edge_cache
crop: [304, 228]
patch: [160, 128]         # train on a random 160x128 window of each 304x228 draw (CPU budget); validate on whole crops
optimizer: adam
lr: 0.001                 # relative models (gain = median, not 10 m) fit at 1e-3 without oscillating (models/README.md)
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 6
max_minutes: 60
seed: 0
device: cpu
threads: 1
