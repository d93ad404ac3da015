"""Flight companion for decentralized multi-UAV dynamic encirclement.

Layers, bottom to top (imports only point downward):

* ``companion.control``  pure core: model, polar transform, feedback
  linearization, formation law, LMPC, system identification. No sockets,
  clocks or logging.
* ``companion.config``   YAML -> frozen dataclasses, validated once.
* ``companion.lab.simulate`` / ``companion.lab.report``  in-process closed loop and
  its convergence metrics, CSV and plot.
* ``companion.cli``      the ``companion`` entry point; the only place that
  configures logging.
"""

__version__ = "0.1.0"
