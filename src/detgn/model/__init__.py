"""The TGN network (DCT -> GAT-Res -> IDCT -> TCN encoder/decoder) and its deep ensemble."""
