"""From flight logs to an identified vehicle: choose the logs per model part, fit, validate.

This is what ``sysid fit`` runs (:func:`identify`); :mod:`sysid.report` turns the result into
``vehicle.toml``, ``fit.json``, ``report.md`` and plots. One module per step:

- :mod:`.classify`: read a log onto the grid and decide what it identifies (metadata of our
  recordings, else excitation energy);
- :mod:`.attitude`: first order plus delay per axis (thesis eq. 1-9), one log or several
  jointly, validation, the common delay of the vehicle file;
- :mod:`.thrust`: thrust-map samples from hover with weights or from motion and the map
  (eq. 1-11), with where ``b_T`` comes from;
- :mod:`.assemble`: the whole identification and the identified vehicle file.
"""

from sysid.identify.assemble import PARTS, FitOptions, Identification, IdentifyError, identify
from sysid.identify.attitude import AttitudeResult, Trace
from sysid.identify.classify import FlightData
from sysid.identify.thrust import ThrustResult

__all__ = [
    "PARTS",
    "AttitudeResult",
    "FitOptions",
    "FlightData",
    "Identification",
    "IdentifyError",
    "ThrustResult",
    "Trace",
    "identify",
]
