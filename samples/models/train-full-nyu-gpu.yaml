# Retrain EDNet on the full NYU-Depth-v2 training set with a GPU (the paper's schedule).
# Data: Ma & Karaman's nyudepthv2 .h5 download (train/<scene>/*.h5, 47,584 frames of 249 scenes; val/official/*.h5 = the 654 test frames).
#   depthkit train samples/models/train-full-nyu-gpu.yaml --set data=/path/to/nyudepthv2/train
#   torchrun --nproc_per_node 4 -m depthkit.training samples/models/train-full-nyu-gpu.yaml --set data=...   # 4 GPUs, DDP (NCCL)
data: /path/to/nyudepthv2/train
protocol: auto            # 640x480 -> nearest x0.5 -> 304x228 centre crop (Ma et al.)
val_fraction: 0.02        # a few whole scenes held out (scene-wise)
val_limit: 500
out_dir: runs/ednet44-nyu-full
model: {name: ednet, variant: 44, phi: 0, base_width: 32, in_channels: 4}
loss: edge_l1
alpha: 100
edges: {segment: felzenszwalb, edge: canny}   # swap in a semantic segmenter plugin if you have one
samples: 200
crop: [304, 228]
augment: true
optimizer: sgd
lr: 0.01
momentum: 0.9
weight_decay: 0.0001
lr_step: 5
lr_gamma: 0.8
batch_size: 16
epochs: 15
device: cuda
amp: true
workers: 8
seed: 0
