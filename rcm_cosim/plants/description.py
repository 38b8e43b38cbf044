"""Write a model's ``modelDescription.xml`` for FMI 2.0 and 3.0 (Co-Simulation and Model Exchange in one).

Both come from the same :class:`~rcm_cosim.plants.spec.ModelSpec`: the same names (arrays stay
scalarised, ``q_ref[1]``...), causality, variability, units, starts, bounds and dependencies, so results
compare by name. FMI 2.0 has only the Real, Integer and Boolean variables (:data:`FMI2_TYPES`; the others
are left out of that build), numbered from 0 within each type as in the C storage. FMI 3.0 numbers every
variable once across all types (:func:`value_references3`) and declares event indicators as variables
(``event_indicator[1..n]``).

Dependencies (``ModelStructure``): an output or derivative lists the inputs and states it depends on
directly, an initial unknown the inputs and parameters; a variable that declares none (variables.json
has no ``dependencies``) gets no attribute, which FMI reads as "depends on every known".
"""

from __future__ import annotations

from typing import Any
from xml.sax.saxutils import escape, quoteattr

from rcm_cosim import __version__
from rcm_cosim.plants.spec import DISPLAY_UNITS, FLOAT_TYPES, FMI3_TYPES, TYPES, UNITS, FmuBuildError, ModelSpec, Variable

#: Placeholder of the GUID / instantiation token until the content hash is known.
GUID_TOKEN = "@GUID@"

#: Name of the FMI 3.0 event-indicator variables (``event_indicator[1]``...); fmi3.c and instance.c
#: name them the same way in messages.
EVENT_INDICATOR_NAME = "event_indicator"


def _xml_num(x: Any, type_: str) -> str:
    if type_ == "Boolean":
        return "true" if x else "false"
    if type_ not in FLOAT_TYPES:
        return str(int(x))
    return repr(float(x))


def _value_attrs(v: Variable) -> list[str]:
    """start, min and max attributes of a variable that has them."""
    return [f'{key}="{_xml_num(getattr(v, key), v.type)}"' for key in ("start", "min", "max")
            if getattr(v, key) is not None]


def _units(variables: list[Variable]) -> list[str]:
    lines = ['  <UnitDefinitions>']
    for unit in sorted({v.unit for v in variables if v.type in FLOAT_TYPES}):
        base = UNITS[unit]
        base_xml = "<BaseUnit " + " ".join(f'{k}="{e}"' for k, e in base.items()) + "/>" if base else ""
        disp_xml = "".join(f'<DisplayUnit name="{n}" factor="{f!r}"/>' for n, f in DISPLAY_UNITS.get(unit, ()))
        lines.append(f'    <Unit name="{escape(unit)}">{base_xml}{disp_xml}</Unit>')
    return lines + ['  </UnitDefinitions>']


def _type_definitions(spec: ModelSpec, fmi_version: str) -> list[str]:
    """The enumeration types (FMI 3.0 only: FMI 2.0 builds leave Enumeration variables out)."""
    if fmi_version == "2.0" or not spec.enumerations:
        return []
    lines = ['  <TypeDefinitions>']
    for name, items in spec.enumerations.items():
        lines.append(f'    <EnumerationType name="{escape(name)}">')
        lines += [f'      <Item name="{escape(item)}" value="{k}"/>' for k, item in enumerate(items, start=1)]
        lines.append('    </EnumerationType>')
    return lines + ['  </TypeDefinitions>']


def _header_tail(spec: ModelSpec, variables: list[Variable], fmi_version: str) -> list[str]:
    """The lines from UnitDefinitions to the opening ModelVariables tag.

    Units of the float variables with their SI base units and display units, the enumeration types, the
    log categories ``sources/common/instance.c`` uses, and the default experiment.
    """
    exp = spec.default_experiment
    return _units(variables) + _type_definitions(spec, fmi_version) + [
        '  <LogCategories>',
        '    <Category name="logStatusError" description="Errors (always logged)"/>',
        '    <Category name="logStatusWarning" description="Warnings (always logged)"/>',
        '    <Category name="logInfo" description="Information: initialisation"/>',
        '  </LogCategories>',
        f'  <DefaultExperiment startTime="{float(exp["start"])!r}" stopTime="{float(exp["stop"])!r}" '
        f'tolerance="{float(exp.get("tolerance", 1e-6))!r}" stepSize="{float(exp["step"])!r}"/>',
        '  <ModelVariables>',
    ]


def _dependency_attrs(names: tuple[str, ...] | None, ref: dict[str, int], where: str) -> str:
    """`` dependencies="..." dependenciesKind="..."`` (empty when not declared)."""
    if names is None:
        return ""
    missing = [n for n in names if n not in ref]
    if missing:
        raise FmuBuildError(f"{where}: depends on {missing}, which this FMI version's build leaves out")
    refs = " ".join(str(ref[n]) for n in names)
    if not names:
        return ' dependencies=""'
    kinds = " ".join("dependent" for _ in names)
    return f' dependencies="{refs}" dependenciesKind="{kinds}"'


def _unknown_groups(spec: ModelSpec, variables: list[Variable]) -> tuple[list, list, list]:
    """Outputs, state derivatives (in state order) and initial unknowns."""
    outputs = [v for v in variables if v.causality == "output"]
    by_state = {v.derivative_of: v for v in variables if v.derivative_of}
    derivs = [by_state[s.name] for s in variables if s.state]
    initial = [v for v in variables if v.causality == "output" or v.derivative_of or v.state]
    return outputs, derivs, initial


def _structure2(spec: ModelSpec, variables: list[Variable]) -> list[str]:
    index = {v.name: k for k, v in enumerate(variables, start=1)}
    outputs, derivs, initial = _unknown_groups(spec, variables)
    lines = ['  <ModelStructure>']
    for tag, group, key in (("Outputs", outputs, "dependencies"), ("Derivatives", derivs, "dependencies"),
                            ("InitialUnknowns", sorted(initial, key=lambda v: index[v.name]), "initial_dependencies")):
        if group:
            lines.append(f'    <{tag}>')
            lines += [f'      <Unknown index="{index[v.name]}"'
                      f'{_dependency_attrs(getattr(v, key), index, f"{spec.name} {v.name}")}/>' for v in group]
            lines.append(f'    </{tag}>')
    return lines + ['  </ModelStructure>']


def _scalar_variable2(k: int, v: Variable, index: dict[str, int]) -> list[str]:
    attrs = [f'name="{v.name}"', f'valueReference="{v.value_reference}"', f"description={quoteattr(v.description)}",
             f'causality="{v.causality}"', f'variability="{v.variability}"']
    inner = []
    if v.type == "Real":
        inner.append(f'unit="{escape(v.unit)}"')
        if v.derivative_of:
            inner.append(f'derivative="{index[v.derivative_of]}"')
    inner += _value_attrs(v)
    element = f'      <{v.type} {" ".join(inner)}/>' if inner else f'      <{v.type}/>'
    return [f'    <!-- {k} -->', f'    <ScalarVariable {" ".join(attrs)}>', element, '    </ScalarVariable>']


def model_description_xml(spec: ModelSpec, guid: str = GUID_TOKEN, c_files: tuple[str, ...] = ()) -> str:
    """modelDescription.xml of one model (FMI 2.0, Co-Simulation and Model Exchange).

    Parameters
    ----------
    spec : ModelSpec
    guid : str
        The FMU's GUID (the build derives it from the content hash).
    c_files : tuple of str
        C files listed under SourceFiles (in sources/).
    """
    variables = spec.fmi2_variables()
    index = {v.name: k for k, v in enumerate(variables, start=1)}
    state = "false" if spec.co_simulation_only else "true"
    common = (f'canGetAndSetFMUstate="{state}" canSerializeFMUstate="{state}" '
              'providesDirectionalDerivative="false"')
    files = "".join(f'\n      <File name="{f}"/>' for f in c_files)
    source_block = f"\n    <SourceFiles>{files}\n    </SourceFiles>\n  " if c_files else ""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription',
        '  fmiVersion="2.0"',
        f'  modelName="{spec.name}"',
        f'  guid="{guid}"',
        f'  description={quoteattr(spec.description)}',
        f'  generationTool="rcm-cosim {__version__} (rcm_cosim.plants.build)"',
        '  variableNamingConvention="structured"',
        f'  numberOfEventIndicators="{spec.event_indicators}">',
        f'  <ModelExchange modelIdentifier="{spec.name}" completedIntegratorStepNotNeeded="true" '
        f'{common}>{source_block}</ModelExchange>',
        f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true" '
        f'canInterpolateInputs="false" maxOutputDerivativeOrder="0" {common}>{source_block}</CoSimulation>',
    ]
    if spec.co_simulation_only:
        del lines[-2]
    lines += _header_tail(spec, variables, "2.0")
    for k, v in enumerate(variables, start=1):
        lines += _scalar_variable2(k, v, index)
    lines += ['  </ModelVariables>'] + _structure2(spec, variables) + ['</fmiModelDescription>', '']
    return "\n".join(lines)


def value_references3(spec: ModelSpec) -> dict[str, int]:
    """FMI 3.0 value reference of every variable (and event indicator) by name.

    FMI 3.0 wants one reference per variable across all types, while the C storage (and FMI 2.0)
    numbers each type from 0. The rule, shared with ``sources/common/fmi3.c``: the storages follow each
    other in the order of :data:`~rcm_cosim.plants.spec.TYPES` (Float64 first, keeping its FMI 2.0
    references, then Int32, Boolean, Float32, Int8, UInt8, Int16, UInt16, UInt32, Int64, UInt64,
    Enumeration), each numbered from the end of the previous one; then the event indicators
    (``event_indicator[j]``, 1-based).
    """
    offset, first = {}, 0
    for t in TYPES:
        offset[t] = first
        first += len(spec.by_type(t))
    vrs = {v.name: offset[v.type] + v.value_reference for v in spec.variables}
    for j in range(1, spec.event_indicators + 1):
        vrs[f"{EVENT_INDICATOR_NAME}[{j}]"] = first + j - 1
    return vrs


def _variable3(v: Variable, vrs: dict[str, int]) -> str:
    attrs = [f'name="{v.name}"', f'valueReference="{vrs[v.name]}"', f"description={quoteattr(v.description)}",
             f'causality="{v.causality}"', f'variability="{v.variability}"']
    if v.type in FLOAT_TYPES:
        attrs.append(f'unit="{escape(v.unit)}"')
    if v.declared_type is not None:
        attrs.append(f'declaredType="{escape(v.declared_type)}"')
    attrs += _value_attrs(v)
    if v.derivative_of:
        attrs.append(f'derivative="{vrs[v.derivative_of]}"')
    return f'    <{FMI3_TYPES[v.type]} {" ".join(attrs)}/>'


def _structure3(spec: ModelSpec, vrs: dict[str, int], indicators: list[str]) -> list[str]:
    outputs, derivs, initial = _unknown_groups(spec, list(spec.variables))
    lines = ['  <ModelStructure>']
    for tag, group, key in (("Output", outputs, "dependencies"), ("ContinuousStateDerivative", derivs, "dependencies"),
                            ("InitialUnknown", initial, "initial_dependencies")):
        lines += [f'    <{tag} valueReference="{vrs[v.name]}"'
                  f'{_dependency_attrs(getattr(v, key), vrs, f"{spec.name} {v.name}")}/>' for v in group]
    lines += [f'    <EventIndicator valueReference="{vrs[n]}"/>' for n in indicators]
    return lines + ['  </ModelStructure>']


def model_description_xml3(spec: ModelSpec, token: str = GUID_TOKEN) -> str:
    """modelDescription.xml of one model (FMI 3.0, Co-Simulation and Model Exchange).

    Same variables, names, units, starts, bounds and dependencies as :func:`model_description_xml`, plus
    the variables of the types only FMI 3.0 has; event indicators are variables ``event_indicator[1..n]``
    (local, continuous Float64). The source files are listed in ``sources/buildDescription.xml``
    (:func:`build_description_xml`).

    Parameters
    ----------
    spec : ModelSpec
    token : str
        The instantiation token (the build derives it from the content hash).
    """
    vrs = value_references3(spec)
    state = "false" if spec.co_simulation_only else "true"
    state_attrs = (f'canGetAndSetFMUState="{state}" canSerializeFMUState="{state}" '
                   'providesDirectionalDerivatives="false"')
    early = "true" if spec.event_update else "false"  # only to end a step where the model asks to terminate
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        '<fmiModelDescription',
        '  fmiVersion="3.0"',
        f'  modelName="{spec.name}"',
        f'  instantiationToken="{token}"',
        f'  description={quoteattr(spec.description)}',
        f'  generationTool="rcm-cosim {__version__} (rcm_cosim.plants.build)"',
        '  variableNamingConvention="structured">',
        f'  <ModelExchange modelIdentifier="{spec.name}" needsCompletedIntegratorStep="false" {state_attrs}/>',
        f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true" '
        f'maxOutputDerivativeOrder="0" hasEventMode="false" providesIntermediateUpdate="false" '
        f'mightReturnEarlyFromDoStep="{early}" {state_attrs}/>',
    ]
    if spec.co_simulation_only:
        del lines[-2]
    lines += _header_tail(spec, list(spec.variables), "3.0")
    lines += [_variable3(v, vrs) for v in spec.variables]
    indicators = [f"{EVENT_INDICATOR_NAME}[{j}]" for j in range(1, spec.event_indicators + 1)]
    for j, name in enumerate(indicators, start=1):
        # no unit: an indicator is any function whose sign change marks a state event
        lines.append(f'    <Float64 name="{name}" valueReference="{vrs[name]}" description="Event indicator {j} '
                     f'(Model Exchange: a sign change is a state event; see the equations)" causality="local" '
                     f'variability="continuous"/>')
    lines += ['  </ModelVariables>'] + _structure3(spec, vrs, indicators) + ['</fmiModelDescription>', '']
    return "\n".join(lines)


def build_description_xml(spec: ModelSpec, c_files: tuple[str, ...]) -> str:
    """``sources/buildDescription.xml`` of an FMI 3.0 FMU: the C files and include folder to compile."""
    files = "".join(f'\n      <SourceFile name="{escape(f)}"/>' for f in c_files)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<fmiBuildDescription fmiVersion="3.0">\n'
        f'  <BuildConfiguration modelIdentifier="{spec.name}" description="C99; needs the FMI 3.0 headers '
        f'(fmi3Functions.h and the two it includes) on the include path">\n'
        f'    <SourceFileSet language="C99">{files}\n'
        '      <IncludeDirectory name="."/>\n'
        '    </SourceFileSet>\n'
        '  </BuildConfiguration>\n'
        '</fmiBuildDescription>\n'
    )
