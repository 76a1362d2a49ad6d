from ._markers import Marker
PAPER_MARKERS = tuple(Marker(n, j) for n, j in [
    ("LSHO", "Left Shoulder"), ("RSHO", "Right Shoulder"), ("LTHI", "Left Thigh"), ("RTHI", "Right Thigh"),
    ("LKNE", "Left Shin"), ("RKNE", "Right Shin"), ("LANK", "Left Foot"), ("RANK", "Right Foot"),
    ("LTOE", "Left Toe"), ("RTOE", "Right Toe")])
