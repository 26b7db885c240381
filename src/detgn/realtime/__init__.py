"""Real-time forecasting: poses one at a time from a tracker, a forecast (or a status saying why not) out.

- :mod:`detgn.realtime.stream`: the observation window and the input checks (pure numpy, no model);
  its docstring is the contract for faulty input.
- :mod:`detgn.realtime.backends`: what runs the network (torch eager or compiled, fp32 or bf16; ONNX).
- :mod:`detgn.realtime.predictor`: :class:`~detgn.realtime.predictor.Predictor`, which joins them and
  draws the uncertainty boundaries, and the explicit process-wide steps of a serving process.
- :mod:`detgn.realtime.serve`: ``detgn serve``, a predictor on a live pose stream (Zenoh or stdin) with
  its formats (:mod:`~detgn.realtime.wire`), transports (:mod:`~detgn.realtime.transport`) and pictures
  (:mod:`~detgn.realtime.views`: ROS 2 markers, Foxglove).

This package imports nothing on its own, so ``import detgn.realtime.stream`` loads no torch.
"""
