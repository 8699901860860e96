"""
What drives the solution during a GPS outage.

The KF's own mechanization (method kf), or a second mechanization started from it (paper
Fig. 4): dead reckoning on the raw sensors (dr) or RISS mechanization II driven by the
PCI-corrected azimuth of eq. (13) (kfpci).
"""

from riss_kfpci.core import riss
from riss_kfpci.core.config import Method
from riss_kfpci.core.frames import wrap_two_pi
from riss_kfpci.core.kfpci import PciComponent


class OutageSolver:
    """
    Mechanization II of methods dr and kfpci, from the outage start until GPS is back.

    :param pci: the engine's PCI component (``NoPci`` for dr and kf).
    """

    def __init__(self, method: Method, pci: PciComponent):
        self.method = method
        self.pci = pci
        self.runs_mechanization_ii = method is not Method.KF  # dr and kfpci do, kf does not
        self.secondary: riss.RissState | None = None

    @property
    def active(self) -> bool:
        """True while mechanization II drives the solution."""
        return self.secondary is not None

    def step(self, nav: riss.RissState, raw_rate_radps: float, raw_speed_mps: float,
             compensated_radps: float, speed_mps: float, dt_s: float, stationary: bool) -> None:
        """
        One gyro sample of mechanization II, started from mechanization I (``nav``) if needed.

        dr: the raw sensors, without the KF's sensor-error estimates; kfpci: the compensated
        ones, and at each 1 s epoch the PCI azimuth correction (eq. 13).
        """
        if self.secondary is None:
            self.secondary = nav
            self.pci.start_outage()
        if self.method is Method.DR:
            self.secondary = riss.step(self.secondary, raw_rate_radps, raw_speed_mps, dt_s)
            return
        self.secondary = riss.step(self.secondary, compensated_radps, speed_mps, dt_s,
                                   hold_heading=stationary)
        azimuth_step = self.pci.outage_step()
        if azimuth_step is not None:
            self.secondary = self.secondary._replace(
                azimuth_rad=wrap_two_pi(self.secondary.azimuth_rad - azimuth_step))

    def turn(self, rotation_rad: float) -> None:
        """Turn mechanization II by a compensated rotation it held back in a stop (z up)."""
        if self.secondary is not None and self.method is not Method.DR:
            self.secondary = self.secondary._replace(
                azimuth_rad=wrap_two_pi(self.secondary.azimuth_rad - rotation_rad))

    def on_feedback(self, north_m: float, east_m: float, azimuth_rad: float) -> None:
        """
        Correct mechanization II of kfpci with an update inside the outage (a zero-rate one).

        It differs from the KF's mechanization only by the PCI correction.
        """
        if self.secondary is not None and self.method is Method.KFPCI:
            self.secondary = riss.corrected(self.secondary, north_m, east_m, azimuth_rad)

    def end(self) -> None:
        """
        GPS is back: the KF's own mechanization continues (its covariance describes it).

        Called at every GPS message; the PCI component hears of an outage's end only.
        """
        if self.secondary is None:
            return
        self.secondary = None
        self.pci.end_outage()
