"""Many problems at once: sweeps with continuation (`sweep`), the paper's
experiments and `reproduce` (`paper`), design-space studies (`explore`)."""
