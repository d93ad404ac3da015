"""The lab: tools that run the team on one machine and judge it; never imported by the daemon.

* ``scenario``  scenario files: the team, its starts, plant, interface, faults, what a run must achieve
* ``simulate``  in-process closed loop: N controllers x N plants
* ``swarm``     N sim-vehicle + N companion processes over real UDP, watched as a GCS, judged
* ``sitl``      the same with the real ArduCopter SITL / PX4 SIH (``../shared/autopilots``)
* ``report``    convergence metrics, the table, CSV, the paper-style plot (shared by all three)

They need the ``lab`` extra (cvxpy, matplotlib) only for the reference MPC and the plots, and
``sim_vehicle`` (in the same wheel) for the emulated vehicles.  A companion computer's flight
install runs ``companion --sysid N``, which imports none of this (tests/test_import_boundary.py).
"""

