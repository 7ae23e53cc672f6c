"""Layer 6, deployment: predictors, the streaming relocalizer and ONNX export."""
