"""LeRobot dataset directories (format v3.0, and v2.1) read into ISP's convention and written from
robomimic files, with pyarrow (parquet) and PyAV (MP4), without the ``lerobot`` package.

``meta``: info.json and the episode index; ``video``: decoding and encoding camera streams;
``mapping``: which features hold ISP's inputs and how their orientations are written;
``reader``: structure and value checks, one episode in ISP's arrays; ``source``: the episodes a
DataConfig selects, for the decoded store; ``checks``: ``isp data info|check``; ``writer``:
``isp export`` both ways.
"""
