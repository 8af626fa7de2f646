"""Wide-area communication channel: the impairment model (pure) and the ``tcsc_channel`` relay node."""
from tcsc_control.channel.impairment import (Delivery, ImpairedChannel, ImpairmentConfig,
                                             ImpairmentConfigError)

__all__ = ['Delivery', 'ImpairedChannel', 'ImpairmentConfig', 'ImpairmentConfigError']
