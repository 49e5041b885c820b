"""A trained network at work: prediction on pairs (``predict``; ``predictor``, the
:class:`StereoPredictor` of a loop over pairs), depth and 3D points (``depth``), point-cloud
files and pictures (``pointcloud``), confidence masks (``confidence``), the pipeline of
sequences (``pipeline``), evaluation on data sets (``evaluate``), the authors' metrics
(``metrics``), colour pictures (``visualize``), the classical baseline (``baselines``), the
Motorcycle demo (``demo``) and deployment formats (``export``)."""
