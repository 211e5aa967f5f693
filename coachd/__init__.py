"""coachd — teach a robot arm a motor skill while it moves.

Policy Search (PI²) combined with human corrective advice (COACH), after
Celemin et al., IJRR 2019. See ``docs/`` and the README for the layout.
"""

__version__ = "0.1.0"
