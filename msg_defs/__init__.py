"""tcsc_wac wire contract: topics, array layouts, QoS (see msg_defs/README.md)."""
from msg_defs.contract import (ARMATURE_CURRENTS, AUTH_LABELS, TOPIC_NUMBERS, AuthTrailer, CLOCK_TOPIC, DIAGNOSTICS_TOPIC, EVENT_CODES, EVENT_NAMES, GRID_EVENTS, PMU_FRAMES,
                               PMU_STAT_INVALID, PMU_STAT_UNSYNC, pmu_channel_name, parse_pmu_channel,
                               encode_pmu_frames, pmu_blocks,
                               ROTOR_ANGLES, ROTOR_SPEEDS, SUSCEPTANCE_CMD, TCSC_PHASORS, TOPICS,
                               LabelledArray, MalformedMessage, TopicSpec, decode, decode_any, encode,
                               encode_serialized)

__all__ = ['ARMATURE_CURRENTS', 'AUTH_LABELS', 'TOPIC_NUMBERS', 'AuthTrailer', 'CLOCK_TOPIC', 'DIAGNOSTICS_TOPIC', 'EVENT_CODES', 'EVENT_NAMES', 'GRID_EVENTS', 'PMU_FRAMES',
           'PMU_STAT_INVALID', 'PMU_STAT_UNSYNC', 'pmu_channel_name', 'parse_pmu_channel',
           'encode_pmu_frames', 'pmu_blocks', 'ROTOR_ANGLES', 'ROTOR_SPEEDS', 'SUSCEPTANCE_CMD', 'TCSC_PHASORS', 'TOPICS',
           'LabelledArray', 'MalformedMessage', 'TopicSpec', 'decode', 'decode_any', 'encode',
           'encode_serialized']
