<?xml version="1.0" encoding="UTF-8"?>
<!-- Template of the model description of ExoKneeIdealC (gacpp/fmu/native.py replaces @GUID@
     and each @CS_...@ by the number of gacpp/core/paper.py that exoknee_ideal.c takes from
     cs_facts.h). The value references and other start values must agree with exoknee_ideal.c
     (tests/test_c_plant.py checks it through the binary). -->
<fmiModelDescription
  fmiVersion="2.0"
  modelName="ExoKneeIdealC"
  guid="@GUID@"
  description="Rigid two-phase knee plant (ideal scenario of the gacpp knee plant), written in C (ETDRK4, 16 sub-steps per ms)"
  author="gacpp project"
  version="1.0"
  generationTool="gacpp.fmu.native (hand-written C source FMU on fmu_src/native)"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="ExoKneeIdealC"
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="exoknee_ideal.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="N.m">
      <BaseUnit kg="1" m="2" s="-2"/>
    </Unit>
    <Unit name="N.m.s/rad">
      <BaseUnit kg="1" m="2" s="-1" rad="-1"/>
    </Unit>
    <Unit name="kg">
      <BaseUnit kg="1"/>
    </Unit>
    <Unit name="kg.m2">
      <BaseUnit kg="1" m="2"/>
    </Unit>
    <Unit name="m">
      <BaseUnit m="1"/>
    </Unit>
    <Unit name="m/s2">
      <BaseUnit m="1" s="-2"/>
    </Unit>
    <Unit name="rad">
      <BaseUnit rad="1"/>
    </Unit>
    <Unit name="rad/s">
      <BaseUnit s="-1" rad="1"/>
    </Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusWarning" description="Log messages with fmi2Warning status."/>
    <Category name="logStatusDiscard" description="Log messages with fmi2Discard status."/>
    <Category name="logStatusError" description="Log messages with fmi2Error status (illegal calls, refused values)."/>
    <Category name="logStatusFatal" description="Log messages with fmi2Fatal status (never used)."/>
    <Category name="logAll" description="Log all messages."/>
  </LogCategories>
  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.001"/>
  <ModelVariables>
    <!-- index 1 -->
    <ScalarVariable name="J_stance" valueReference="0" description="total joint inertia in stance (Table 2 mean), &gt; 0" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_J_STANCE@" unit="kg.m2" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="B_stance" valueReference="1" description="viscous damping in stance (Table 2 mean)" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_B_STANCE@" unit="N.m.s/rad" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="m_stance" valueReference="2" description="mass of the stance gravity term (body over the knee)" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_M_STANCE@" unit="kg" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="l_stance" valueReference="3" description="lever arm of the stance gravity term" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_L_STANCE@" unit="m" min="0"/>
    </ScalarVariable>
    <!-- index 5 -->
    <ScalarVariable name="J_swing" valueReference="4" description="total joint inertia in swing (Table 2 mean), &gt; 0" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_J_SWING@" unit="kg.m2" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="B_swing" valueReference="5" description="viscous damping in swing (Table 2 mean)" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_B_SWING@" unit="N.m.s/rad" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="m_swing" valueReference="6" description="mass of the swing gravity term (shank and foot)" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_M_SWING@" unit="kg" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="l_swing" valueReference="7" description="lever arm of the swing gravity term" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_TABLE2_L_SWING@" unit="m" min="0"/>
    </ScalarVariable>
    <!-- index 9 -->
    <ScalarVariable name="g" valueReference="8" description="gravitational acceleration" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_PAPER_G@" unit="m/s2" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="tau_max" valueReference="9" description="torque saturation of the actuator: tau is clipped to +-tau_max, &gt; 0" causality="parameter" variability="fixed" initial="exact">
      <Real start="@CS_PAPER_TAU_MAX@" unit="N.m" min="0"/>
    </ScalarVariable>
    <ScalarVariable name="theta0" valueReference="10" description="initial knee angle (5 deg, the gait pattern's initial reference)" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.08726646259971647" unit="rad"/>
    </ScalarVariable>
    <ScalarVariable name="omega0" valueReference="11" description="initial knee velocity" causality="parameter" variability="fixed" initial="exact">
      <Real start="0.0" unit="rad/s"/>
    </ScalarVariable>
    <!-- index 13 -->
    <ScalarVariable name="tau" valueReference="12" description="torque command, held over the step" causality="input" variability="continuous">
      <Real start="0.0" unit="N.m"/>
    </ScalarVariable>
    <ScalarVariable name="stance" valueReference="13" description="load side: body (stance) or free shank (swing), held over the step" causality="input" variability="discrete">
      <Boolean start="true"/>
    </ScalarVariable>
    <!-- index 15 -->
    <ScalarVariable name="theta" valueReference="14" description="knee angle (flexion; the ideal sensor measures it exactly)" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <ScalarVariable name="omega" valueReference="15" description="knee angular velocity" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="15" dependencies=""/>
      <Unknown index="16" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="15" dependencies="11"/>
      <Unknown index="16" dependencies="12"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
