"""Seeing people: detectors and their backends, re-id embeddings, ONNX sessions, camera rotation from images."""
