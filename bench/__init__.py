"""Benchmarks of the model, the pipeline stages and the HTTP service: ``python -m bench`` (``make bench``).

Modules: ``models`` (where the ONNX models come from), ``scene`` (a synthetic 640 x 480 RGB-D
scene and the page's bundled example), ``timing`` (percentiles), ``model_bench``, ``pipeline_bench``,
``http_bench`` (the three parts), ``server`` (a real service process on loopback), ``report``
(Markdown, JSON, plot, targets).
"""
