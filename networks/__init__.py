"""torch nn.Modules (Gaussian predictor, coarse-search heads) and their shipped weights in ``weights/``."""
