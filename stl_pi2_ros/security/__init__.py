"""SROS2 for the graphs (no rclpy): who may use which topic, the policy and the keystore."""
