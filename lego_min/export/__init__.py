"""Demo datasets in other projects' formats: `lego-min export lerobot` (LeRobot v3.0)."""

from lego_min.export.lerobot import CODEBASE_VERSION, LeRobotExportConfig, export_lerobot

__all__ = ["CODEBASE_VERSION", "LeRobotExportConfig", "export_lerobot"]
