"""The node graph's protocol without rclpy.

Message headers (``protocol``), lockstep rules (``lockstep``), the learner's state machine
(``learner_machine``), shards and bandwidth.
"""
