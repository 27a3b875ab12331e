"""The contract between the stages: every name, order, unit, bound and default that crosses from
identification (``telemicro_id``) to design (``telemicro_design``) to the runtime
(``telemicro_runtime``), in one place below all three.  It depends on nothing of ours.

=========================  =====================================================================
module                     owns
=========================  =====================================================================
``errors``                 the error bases (input vs solver) every package derives from
``values``                 the one number validator (positive, nonnegative, finite, count)
``parameters``             model parameter specs (units, bounds) and identifiable combinations
``conditions``             the slave's conditions (6), (10), (14) and the gate's comparison
``settings``               typed settings with defaults (the design file's optional sections)
``sections``               the design file's sections, keys, bounds and defaults
``signals``                controller/plant signal names and orders, amplifier ranges
``runtime``                ``[runtime]``: the loop's safety limits and rig link settings
``formats``                experiment files and the C loop's log: kinds, columns, units
``packets``                the online-tuning packet layout and status codes
``io``                     atomic writes and the outputs of one command
``cli``                    the exit-status contract of the command lines
=========================  =====================================================================

Everything here is frozen (tuples, read-only mappings, frozen dataclasses) and checked once when
the module is imported.  The generated C header ``tm_contract.h``
(``telemicro_runtime.contract_c``) is written from these tables.
"""
