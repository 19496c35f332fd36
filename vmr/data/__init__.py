"""Data: animated animal assets, keypoints, synthetic collections, ground-truth and real videos."""
