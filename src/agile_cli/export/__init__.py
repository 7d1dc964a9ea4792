"""Export of the deployable controller (ONNX, TorchScript) with its metadata and parity check."""
