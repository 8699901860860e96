"""
RISS/GPS navigation with a Kalman filter augmented by Parallel Cascade Identification.

Implements Iqbal, Georgy, Korenberg and Noureldin (2010), "Nonlinear Modeling of Azimuth Error for
2D Car Navigation Using Parallel Cascade Identification Augmented with Kalman Filtering".
"""

__version__ = '0.1.0'
