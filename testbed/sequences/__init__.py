"""Which mode sequence is best: enumeration with pruning (`search`) and
partial outer convexification with rounding (`relaxed`)."""
