"""Missions and telemetry over MQTT: topics and payloads, the broker bridge, mission control."""
