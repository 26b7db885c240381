"""Pictures of a forecast and its uncertainty, headless.

- :mod:`detgn.viz.scene`: one forecast window on the full skeleton (observed, truth, mean, members,
  MC samples, optional partner/robot), its joint ellipsoids and segment tubes, and the colours.
- :mod:`detgn.viz.figures`: matplotlib (Agg): the paper-style PNG grid, the animated GIF (Pillow, no
  ffmpeg), the error-vs-horizon plot and the reliability (coverage vs p) plot.
- :mod:`detgn.viz.rerun_rrd`: a rerun recording (optional extra ``rerun``).
- :mod:`detgn.viz.ros_bag`: a ROS 2 bag of ``visualization_msgs/MarkerArray`` (optional extra ``ros``).
- :mod:`detgn.viz.render`: everything above for a forecaster and a set of windows (``detgn viz`` and
  ``detgn demo``), drawn as :class:`detgn.viz.options.VizOptions` says.

Nothing here is imported by ``import detgn``; matplotlib, rerun and rosbags load on first use.
"""
