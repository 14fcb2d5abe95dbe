"""The application floor: what the commands do, below the command line.

It lies below the command line and above the ROS edge, the data and the analysis.

One home for the offline run (:mod:`.offline`): a source (the Turin dataset, a bag) becomes
the inputs of the fusion engine (:mod:`.turin_run`, :mod:`.bag_run`, the GNSS measurements
of :mod:`.measurements`), the same engine the node drives runs through them, and the result
is evaluated and written. ``run``, ``replay``'s offline rebuild, ``batch``, ``calibrate``
and the benchmarks all come through it. No rclpy here but through
:mod:`ins_gnss_fusion.ros.graph` (the live graph of ``replay``).
"""
