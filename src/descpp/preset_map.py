"""Which network preset enhances which extractor's features."""
EXTRACTOR_PRESET = {
    "orb": "orb",
    "orb-opencv": "orb",
    "sift": "sift",
    "sift-opencv": "sift",
    "superpoint": "superpoint",
    "alike": "alike",
}
