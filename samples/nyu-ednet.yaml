# EDNet (the small CPU-trained model in samples/models/) correcting the weight-free default prediction, then SMD.
# depthkit evaluate samples/nyu-ednet.yaml --dataset ../shared/data/nyu_depth_v2 --samples 200 --seed 0 --out out/nyu-ednet
# The model was trained on the prior felzenszwalb -> guided(use: labels) below (samples/nyu.yaml's stages, default
# parameters); predict.ednet refuses, in one line, a pipeline that feeds it another prior. With no predictor before
# it, predict.ednet computes its prior itself. predict.ednet with no checkpoint uses samples/models/ednet32-nyu-small.pt.
stages:
  - {stage: segment, plugin: felzenszwalb}
  - {stage: predict, plugin: guided, params: {use: labels}}
  - {stage: predict, plugin: ednet, params: {device: auto}}
  - {stage: project, plugin: pinhole}
  - {stage: triangulate, plugin: grid}
  - {stage: deform, plugin: smd, params: {iterations: 10}}
  - {stage: rasterize, plugin: raycast}
