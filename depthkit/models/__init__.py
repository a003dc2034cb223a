"""Depth-completion networks: EDNet (compound-scaled encoder-decoder) and the Ma et al. ResNet baseline.

`DepthCompletionNet(spec)` builds either from a spec dict (see `depthkit.models.net`);
`depthkit.models.checkpoint` saves and loads self-describing checkpoints. torch is
imported by the sub-modules only.
"""
