"""System level: datasets, generated stereo sequences, a stereo VO front end in ORB-SLAM2's image,
trajectory evaluation and an ORB vocabulary builder (DBoW2 text format)."""
