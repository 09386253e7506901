"""Message I/O shared by the node and the replay; no ROS import.

:mod:`.cdr` (serialized CDR bytes -> numbers), :mod:`.convert` (message objects -> numpy) and
:mod:`.feed` (either, then dispatched to an estimator).
"""
