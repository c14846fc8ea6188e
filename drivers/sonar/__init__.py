"""Ultrasonic rangers: MaxBotix MaxSonar serial ASCII and Devantech SRF02 serial protocol."""
