"""Interchange formats: the controller as an FMI Co-Simulation FMU, the closed loop as an SSP 1.0
archive, and the same archive run by other co-simulation engines.

"Exchange" here means exchanging models with other tools only; Model Exchange (the FMI interface) is
part of the co-simulation engine, in :mod:`rcm_cosim.cosim.me`.

Modules
-------
native_fmu
    :func:`export_native_controller_fmu` writes the controller (``mpc-fuzzy``, ``mpc``, ``decoupled``) as
    native FMI 2.0 and 3.0 CS FMUs compiled from C (the compiled controller core with the scenario's
    values frozen in); no Python needed by the host. The default of ``rcm-cosim export-fmu`` and of
    :func:`export_ssp`.
controller_fmu
    :func:`export_controller_fmu` writes the controller block (``mpc-fuzzy``, ``mpc``, ``decoupled``) as
    an FMI 2.0 CS FMU made with PythonFMU; the FMU needs a host Python with ``rcm_cosim`` (and
    ``pythonfmu``) installed: ``pip install rcm-cosim[exchange]`` (``--python-controller``).
ssp
    :func:`export_ssp` writes a scenario's closed loop as an SSP 1.0 archive (with the step annotations
    that libcosim and OMSimulator read); :func:`load_ssp` reads one back into a
    :class:`~rcm_cosim.cosim.system.System`; :func:`check_ssp` validates one (SSP 1.0 XSD schemas shipped
    by FMPy, then the FMUs' variables, units and binaries) before any stepping; :func:`run_ssp` runs one
    in our master (``rcm-cosim run system.ssp``).
engines
    The same SSP run by our master, by libcosim and by FMPy's FMU classes, and compared.
trace
    What one engine recorded (:class:`Trace`) and the paper's metrics of it, shared by ``ssp`` and
    ``engines``.

The command-line front ends (``rcm-cosim export-fmu``, ``export-ssp``, ``compare-engines``) are in
:mod:`rcm_cosim.cli.exchange`.
"""
