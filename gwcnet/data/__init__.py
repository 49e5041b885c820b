"""What the network reads: image, disparity and calibration files (``io``; ``calib``, the
geometry that turns disparity into depth), list files and data set discovery (``lists``), the
data sets (``datasets``), the resumable sampler (``sampler``), augmentation and test-time
protocols (``transforms``), the procedural stereo generator (``synthetic``) and scikit-image's
data files (``skimage_data``)."""
