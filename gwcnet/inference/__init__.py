"""A trained network at work: prediction on pairs (``predict``), evaluation on data sets
(``evaluate``), the authors' metrics (``metrics``), colour pictures (``visualize``), the
classical baseline (``baselines``), the Motorcycle demo (``demo``) and deployment formats
(``export``)."""
