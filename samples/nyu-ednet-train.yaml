# Training config of the shipped model samples/models/ednet32-nyu-small.pt (CPU, one thread, <= 60 min).
# The shipped model: depthkit train samples/nyu-ednet-train.yaml --set epochs=8 --set out_dir=runs/ablation/ednet-a1
# (best validation at epoch 2; 30 epochs, as below, never beat it: benchmarks/ednet_training/ednet-a1-30ep.csv).
# EDNet-32 learns a correction to the weight-free default prediction (felzenszwalb -> guided, as in
# samples/nyu.yaml) and a per-pixel confidence that blends it in; see samples/models/README.md.
data: ../shared/data/nyu_depth_v2_train   # 1048 frames, 4 training scenes, 320x240 (research use only)
protocol: none                            # keep 320x240: the augmentation crops 304x228 itself
val_fraction: 0.2                         # holds out the last scene (office_0011, 243 frames)
val_limit: 60
out_dir: runs/ednet32-guided
model:
  name: ednet
  variant: 32
  phi: 0
  base_width: 16
  in_channels: 5          # RGB + sparse + the prior
  residual: true          # predict a correction to the prior
  confidence: true        # and a per-pixel confidence: output = prior + confidence x correction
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
epochs: 30
max_minutes: 60
seed: 0
device: cpu
threads: 1
