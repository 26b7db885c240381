"""Real-time forecasting: poses one at a time from a tracker, a forecast (or a status saying why not) out.

- :mod:`detgn.realtime.stream`: the observation window and the input checks (pure numpy, no model);
  its docstring is the contract for faulty input.
- :mod:`detgn.realtime.backends`: what runs the network (torch eager or compiled, fp32 or bf16; ONNX).
- :mod:`detgn.realtime.predictor`: :class:`~detgn.realtime.predictor.Predictor`, which joins them and
  draws the uncertainty boundaries, and the explicit process-wide steps of a serving process.

This package imports nothing on its own, so ``import detgn.realtime.stream`` loads no torch.
"""
