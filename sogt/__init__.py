"""sogt: the SO-Pose ground-truth toolkit.

Data flows one way: catalog -> scene -> render -> gt -> bop -> train -> eval.
"""

__version__ = "0.1.0"
