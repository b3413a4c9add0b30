"""BOP readers and writers: scene-wise folders, sogt's EXR targets, SO-Pose's pickles."""
