# The main job on the shipped synthetic scene: segment, predict, per-object meshes, SMD, re-render.
# Run: depthkit run samples/room.yaml --out out/room   (inputs are relative to this file)
inputs:
  rgb: room/rgb.png
  sparse: room/sparse.csv
  intrinsics: room/intrinsics.json
  gt: room/depth.png
stages:
  - {stage: segment, plugin: felzenszwalb}
  - {stage: edge, plugin: canny}
  - {stage: predict, plugin: linear}
  - {stage: project, plugin: pinhole}
  - {stage: triangulate, plugin: grid}
  - {stage: deform, plugin: smd, params: {iterations: 10}}
  - {stage: rasterize, plugin: raycast}
