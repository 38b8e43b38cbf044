"""Compiled controller cores and their Python bindings (between ``plants``, whose compiler builds them, and
``blocks``, which run them).

Modules
-------
build        compiles the C sources of ``sources/`` (with the plants' LWR4+ kinematics and dynamics) into a
             shared library, once, cached by content hash
controller   the ctypes binding of the MPC(-fuzzy) controller core (``sources/ctrl.h``)
"""
