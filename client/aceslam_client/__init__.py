"""Light ACE-SLAM client for AR apps: HTTP + sessions + ONNX features; never imports torch."""
