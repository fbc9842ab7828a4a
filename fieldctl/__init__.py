"""fieldctl: decentralized fixed-wing UAV swarm flight control by potential/vortex fields.

The vehicle (:mod:`fieldctl.vehicle`), the autopilot, the field controller, scenarios, the
simulator and the plots. Methods and filters are handed to the simulator; this package never
imports them (see docs/design.md, "Layout and layering").
"""

__version__ = "0.1.0"
