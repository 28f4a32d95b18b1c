"""Data: image folders, augmentation, the synthetic HPatches generator, HPatches and MegaDepth."""
