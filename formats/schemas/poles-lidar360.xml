<?xml version="1.0" encoding="UTF-8"?>
<!--
  A poles-only car: one 360° lidar on the roof that reports pole-like objects (PO) within 30 m,
  nothing else. The vehicle of the [integrity] battery's scenario "poles-lidar" (lbl simulate
  scenarios): the set-up of a localisation benchmark on a real pole map. Provenance and the
  reasoning behind every value: fixtures/vehicle/README.md. A byte-identical copy ships as
  package data (formats/schemas/poles-lidar360.xml).

  VRF = rear-axle centre on the road, x forward, y left, z up; metres, seconds, Hz, degrees.
  The FOV is a 16-gon inscribed in the 30 m circle around the lidar (x = 1.4 m), counter-clockwise.
-->
<vehicle name="poles-lidar360" version="1">

  <sensor id="1" name="lidar360" latency="0.050" rate="10" enabled="true">
    <position x="1.4" y="0" z="1.90" roll="0" pitch="0" yaw="0"/>
    <fov type="polygon">
      <point x="-28.600" y="-0.000"/>
      <point x="-26.316" y="-11.481"/>
      <point x="-19.813" y="-21.213"/>
      <point x="-10.081" y="-27.716"/>
      <point x="1.400" y="-30.000"/>
      <point x="12.881" y="-27.716"/>
      <point x="22.613" y="-21.213"/>
      <point x="29.116" y="-11.481"/>
      <point x="31.400" y="0.000"/>
      <point x="29.116" y="11.481"/>
      <point x="22.613" y="21.213"/>
      <point x="12.881" y="27.716"/>
      <point x="1.400" y="30.000"/>
      <point x="-10.081" y="27.716"/>
      <point x="-19.813" y="21.213"/>
      <point x="-26.316" y="11.481"/>
    </fov>
    <errorModel type="lidar" sigma_d="0.05" sigma_alpha_deg="0.2"/>
    <landmarks>
      <kind name="PO">
        <sprt P_D="0.85" P_G="0.99" beta_NT="0.5" beta_FA="0.1"/>
        <limits minDiameter="0.05" maxDiameter="1.0"/>
      </kind>
    </landmarks>
  </sensor>

  <!-- spec §15 defaults, except the tracking horizon: the lidar sees 28.6 m behind the rear
       axle, so tracks are dropped only behind that (x_vrf < −30 m) rather than at −10 m, where a
       pole still in view would start a second track. -->
  <sprt alpha="0.01" beta="0.01" l0="rates" llrMaxFactor="2" distanceDependent="false"/>
  <association gate="elliptic" P_G="0.99" rectX="1" rectY="1" covariance="innovation"
               optimal="false" plGate="0.75" plWidthGate="0.08"/>
  <tfm horizon="-30" rdpTolerance="0.05">
    <positionUpdate PO="covariance_weighted" DL="covariance_weighted" PL="exponential"
                    exponentialAlpha="0.5"/>
    <motionNoise sigmaPerMetre="0.02" degPerDegree="0.1"/>
  </tfm>
  <plm fMin="200" fMax="1000" epsMin="0.2" epsMax="2" kappa="0.05" smoothingAlpha="0.8"
       nu="0.001" s0="0.02" kS="0.03" psi0Deg="0.1" kPsi="0.05" initHeadingSigmaDeg="2"
       mapRadius="60" sampler="halton" rate="10" beliefWeighting="false"/>
  <seed>0</seed>
</vehicle>
