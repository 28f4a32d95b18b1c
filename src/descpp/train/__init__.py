"""Training: labels and the FastAP booster loss, training pairs, the trainer."""
