"""Standard dynamic models as PSS/E defines them: GENROU, SEXS, IEEEX1, EXDC2, TGOV1, IEEEST.

Each model is a frozen dataclass of its DYR CONs (PSS/E order and units, machine base) that
validates them on construction (:class:`~tcsc_sim.plants.standard.base.ModelDataError` naming
the record and field) and provides ``STATE_NAMES``, ``derivatives(x, inputs)``, ``project(x)``
(limits) and ``initialize(...)`` (equilibrium from the power flow, or
:class:`~tcsc_sim.plants.standard.base.ModelInitError` naming the violated limit). See
docs/standard-models.md.
"""
from tcsc_sim.plants.standard.base import ModelDataError, ModelInitError, RecordInfo
from tcsc_sim.plants.standard.exciters import Exdc2, ExciterInputs, Ieeex1, Sexs
from tcsc_sim.plants.standard.genrou import Genrou, GenrouInputs
from tcsc_sim.plants.standard.governors import GovernorInputs, Tgov1
from tcsc_sim.plants.standard.pss import Ieeest, PssInputs

#: DYR model name -> model class (``cls.from_cons(values, bus=, id=, file=, line=)``)
MODELS = {cls.MODEL: cls for cls in (Genrou, Sexs, Ieeex1, Exdc2, Tgov1, Ieeest)}
KIND = {'GENROU': 'machine', 'SEXS': 'exciter', 'IEEEX1': 'exciter', 'EXDC2': 'exciter',
        'TGOV1': 'governor', 'IEEEST': 'stabilizer'}

__all__ = ['MODELS', 'KIND', 'ModelDataError', 'ModelInitError', 'RecordInfo', 'Genrou',
           'GenrouInputs', 'Sexs', 'Ieeex1', 'Exdc2', 'ExciterInputs', 'Tgov1',
           'GovernorInputs', 'Ieeest', 'PssInputs']
