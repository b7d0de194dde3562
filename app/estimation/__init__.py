"""The per-trip stage of the paper's method (Sec. 3 and 4.1-4.2): from one trip's sensor
streams to its calibration, anchors, gyroscope profiles and offset. See `pipeline`."""
