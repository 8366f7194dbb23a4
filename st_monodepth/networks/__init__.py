"""The network's parts, one module each: shared helpers, the depth network, the motion side."""
