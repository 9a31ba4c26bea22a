"""Grasp datasets: Cornell and Jacquard readers, augmentation, folds, and the torch wrapper.

``base`` (Sample, GraspDataset), ``cornell``, ``jacquard``, ``augment`` and ``splits`` need only
numpy + OpenCV; ``torch_dataset`` needs torch.
"""
