# The default weight-free NYU pipeline: Felzenszwalb segments act as barriers for an edge-aware
# local-plane propagation of the sparse samples (predict.guided, see depthkit/propagation.py).
# depthkit evaluate samples/nyu.yaml --dataset ../shared/data/nyu_depth_v2 --samples 200 --seed 0 --out out/nyu
# Measured (34 frames, 200 samples, seed 0, per-image means): MAE 0.0777 m, RMSE 0.1904 m, ~0.55 s/frame
# on the shared 2-core machine (linear interpolation: 0.1150 / 0.2405); see benchmarks/nyu_accuracy.py.
# Add project/triangulate/deform/rasterize stages (see samples/nyu-ednet.yaml) for per-object meshes;
# the prediction already passes through every sample, so SMD changes it little.
stages:
  - {stage: segment, plugin: felzenszwalb, params: {scale: 200, sigma: 0.8, min_size: 50}}
  - {stage: predict, plugin: guided, params: {use: labels}}
