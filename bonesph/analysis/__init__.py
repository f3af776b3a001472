"""Results -> numbers: the study's processed force curve, density volumes and
compaction maps (and, later, agreement statistics)."""
