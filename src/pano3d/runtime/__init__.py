"""Run-time choices shared by training and inference (precision), below both of them."""
