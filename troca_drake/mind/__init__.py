"""The TROCA mind: MECA's codelets and memories as Drake LeafSystems (paper section 4, Fig. 3).

- ``memory``: ``MemoryObject``, ``container_winner`` and the ``MemoryContainer`` system.
- ``codelet``: the ``Codelet`` shell, a pure ``proc`` inside a thin LeafSystem.
- ``motivation``: MECA's drive formula and the 8 motivational codelets (4.1.4, Fig. 9).
"""

from troca_drake.mind.codelet import DEFAULT_PERIOD, Codelet, always_active, codelet_cycle
from troca_drake.mind.memory import (
                                         MemoryContainer,
                                         MemoryObject,
                                         container_winner,
)
from troca_drake.mind.motivation import (
                                         DRIVE_SLOTS,
                                         MOTIVATIONAL_CODELETS,
                                         Drive,
                                         DriveParams,
                                         MotivationalParams,
                                         drive_activation,
                                         drives_memory,
                                         motivational_codelets,
)

__all__ = ["Codelet", "always_active", "codelet_cycle", "DEFAULT_PERIOD", "MemoryContainer",
           "MemoryObject", "container_winner", "DRIVE_SLOTS", "MOTIVATIONAL_CODELETS", "Drive",
           "DriveParams", "MotivationalParams", "drive_activation", "drives_memory",
           "motivational_codelets"]
