# The main job on the shipped synthetic scene: segment, predict, per-object meshes, SMD, re-render.
# Run: depthkit run samples/room.yaml --out out/room   (inputs are relative to this file)
inputs:
  rgb: room/rgb.png
  sparse: room/sparse.csv
  intrinsics: room/intrinsics.json
  gt: room/depth.png
  labels: room/labels.png      # instance masks, as an external segmenter would give them
stages:
  # objects from the label PNG; swap in the built-in segmenter with --set segment=felzenszwalb
  - {stage: segment, plugin: labels, params: {names: {1: floor, 2: wall, 3: wall, 4: box, 5: box, 6: sphere, 7: cylinder}}}
  - {stage: edge, plugin: canny}
  - {stage: predict, plugin: guided, params: {use: labels}}
  - {stage: project, plugin: pinhole}
  - {stage: triangulate, plugin: grid}
  - {stage: deform, plugin: smd, params: {iterations: 10}}
  - {stage: rasterize, plugin: raycast}
