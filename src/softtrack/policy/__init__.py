"""Policies: the frozen teacher (ONNX + PyTorch mirror); residual and critic later."""
