"""Deployment: predictors, the streaming relocalizer and ONNX export."""
