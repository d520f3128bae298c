"""Recordings: recorder node (bus → MCAP), reader, replay to Rerun, export of
demonstration sets, repair of damaged files."""

from recordings.episodes import Episode, build_episodes, label_episode, load_episodes, trim_episode
from recordings.errors import OutputExistsError, RecordingError
from recordings.export import ExportFilter, export
from recordings.keys import KeyEvents, read_keys
from recordings.reader import JointStateSeries, RawMessage, Recording
from recordings.recorder import Recorder, TopicCounts, new_session_id
from recordings.recorder_config import RecorderConfig
from recordings.repair import RepairReport, repair

__all__ = [
    "Episode", "ExportFilter", "JointStateSeries", "KeyEvents", "OutputExistsError", "RawMessage", "Recorder",
    "RecorderConfig", "Recording", "RecordingError", "RepairReport", "TopicCounts", "build_episodes", "export",
    "label_episode", "load_episodes", "new_session_id", "read_keys", "repair", "trim_episode",
]
