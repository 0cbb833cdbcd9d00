"""The thin rclpy layer: observer and detector nodes."""
