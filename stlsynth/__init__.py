"""stlsynth: neural-network feedback controllers for DT-STL tasks by controller dropout."""

__version__ = "0.1.0"
