"""st_monodepth: unsupervised monocular depth, egomotion and camera intrinsics from stereo
video with one network (Chen et al., IROS 2021), in TensorFlow / Keras 3."""
__version__ = "0.1.0"
