"""Deployable exports: a trained residual and its frozen teacher as one ONNX graph (`softtrack export`)."""
