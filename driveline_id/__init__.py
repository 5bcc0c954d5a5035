"""drvid: driveline parameter identification and control for heavy trucks.

The method is Pettersson (1996), *Driveline Modeling and Principles for Speed
Control and Gear-Shift Control*; equation numbers in docstrings refer to it.
"""

__version__ = "0.1.0"
