"""Evaluation: HPatches MMA (D2-Net protocol), reports and plots."""
