"""Export of the deployable controller (ONNX, torch.export .pt2) with its metadata and parity check."""
