"""ordertrack engine: pure computation on arrays and files.

Video reading, preprocessing, parametric templates, the genetic algorithm, the
three-stage tracker, IAS estimation, computed order tracking, synthetic test
videos and plots. Nothing here imports the service layer or HTTP code.
"""

__version__ = "0.1.0"
