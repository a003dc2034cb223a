# EDNet (the small CPU-trained model in samples/models/) followed by SMD.
# depthkit evaluate samples/nyu-ednet.yaml --dataset ../shared/data/nyu_depth_v2 --samples 200 --seed 0 --out out/nyu-ednet
# predict.ednet with no checkpoint uses samples/models/ednet32-nyu-small.pt; pass checkpoint: PATH for your own.
stages:
  - {stage: segment, plugin: felzenszwalb, params: {scale: 200}}
  - {stage: predict, plugin: ednet, params: {device: auto}}
  - {stage: project, plugin: pinhole}
  - {stage: triangulate, plugin: grid}
  - {stage: deform, plugin: smd, params: {iterations: 10}}
  - {stage: rasterize, plugin: raycast}
