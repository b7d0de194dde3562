"""Converters from real phone-logger exports to the project's ``roadgrade.trip/v1`` format.

Each importer reads its logger's files by header name, puts every stream on one UNIX-epoch clock,
converts units and sign conventions to the contract's (acceleration with gravity in m/s^2,
Android axes and signs; gyroscope rad/s; GPS speed m/s), and says in `ImportResult.notes` what it
dropped or converted. Uploads are untrusted: archives are read in memory within size limits.
"""

from app.importers.archive import DEFAULT_LIMITS, ArchiveLimits
from app.importers.detect import detect_format, import_file
from app.importers.phyphox import import_phyphox
from app.importers.result import ImportResult, LoggerFormatError
from app.importers.sensorlog import import_sensorlog
from app.importers.sensorlogger import import_sensorlogger
from app.importers.sensorlogger_push import assemble_sensorlogger_push
from app.importers.torque import import_torque, obd_speed_from_torque
from app.importers.vehicle_speed import import_can_speed_csv, merge_obd_speed

__all__ = [
    "DEFAULT_LIMITS",
    "ArchiveLimits",
    "ImportResult",
    "LoggerFormatError",
    "assemble_sensorlogger_push",
    "detect_format",
    "import_can_speed_csv",
    "import_file",
    "import_phyphox",
    "import_sensorlog",
    "import_sensorlogger",
    "import_torque",
    "merge_obd_speed",
    "obd_speed_from_torque",
]
