<?xml version="1.0" encoding="UTF-8"?>
<!--
  The dissertation's test vehicle (Audi A7; Stess 2017, §3.1, App. A, Tab. 5.1) as an lbl vehicle
  configuration (spec §4.1, §4.3). Schema: formats/schemas/vehicle.xsd. Provenance and the
  reasoning behind every value: fixtures/vehicle/README.md.

  VRF = rear-axle centre on the road, x forward, y left, z up; metres, seconds, Hz, degrees.
  Front bumper at x = 3.9, rear bumper at x = -1.1. FOV polygons are counter-clockwise in VRF.
  Camera heights are not repeated in <errorModel>: they default to the position's z.

  A copy of this file ships as package data (formats/schemas/test-vehicle.xml); the two must stay
  byte-identical (tests/formats/test_vehicle_config.py checks it).
-->
<vehicle name="test-vehicle" version="1">

  <!-- 4-layer laser scanner in the front bumper: dashes and arrows (DL), poles (PO). -->
  <sensor id="1" name="lidar" latency="0.045" rate="25" enabled="true">
    <position x="3.9" y="0" z="0.30" roll="0" pitch="0" yaw="0"/>
    <fov type="polygon">
      <point x="3.9" y="-5"/>
      <point x="28.9" y="-5"/>
      <point x="28.9" y="5"/>
      <point x="3.9" y="5"/>
    </fov>
    <errorModel type="lidar" sigma_d="0.10" sigma_alpha_deg="3"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.73" P_G="0.99" beta_NT="0.698" beta_FA="0.254"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PO">
        <sprt P_D="0.696" P_G="0.99" beta_NT="0.459" beta_FA="0.26"/>
        <limits minDiameter="0.05" maxDiameter="1.0"/>
      </kind>
    </landmarks>
  </sensor>

  <!-- Front mono camera behind the windscreen. The dissertation left it out of mapping and
       localisation because of its low detection rates (Tab. 5.1); so does this file. -->
  <sensor id="2" name="front_camera" latency="0.085" rate="36" enabled="false">
    <position x="1.9" y="0" z="1.30" roll="0" pitch="0" yaw="0"/>
    <fov type="polygon">
      <point x="5" y="-5"/>
      <point x="30" y="-12.5"/>
      <point x="30" y="12.5"/>
      <point x="5" y="5"/>
    </fov>
    <errorModel type="camera" focal_px="1484" sigma_px="1"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.569" P_G="0.99" beta_NT="0.46" beta_FA="0.381"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PL">
        <sprt P_D="0.548" P_G="0.99" beta_NT="0.566" beta_FA="0.313"/>
        <limits minLength="1" minWidth="0.05" maxWidth="0.8"/>
      </kind>
    </landmarks>
  </sensor>

  <!-- Four fisheye cameras of the surround view, treated as rectified cameras looking outwards
       (focal length about 370 px). -->
  <sensor id="3" name="fisheye_front" latency="0.050" rate="30" enabled="true">
    <position x="3.9" y="0" z="0.525" roll="0" pitch="0" yaw="0"/>
    <fov type="polygon">
      <point x="3.9" y="-2.5"/>
      <point x="9.9" y="-2.5"/>
      <point x="9.9" y="2.5"/>
      <point x="3.9" y="2.5"/>
    </fov>
    <errorModel type="camera" focal_px="370" sigma_px="1"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.81" P_G="0.99" beta_NT="0.767" beta_FA="0.16"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PL">
        <sprt P_D="0.75" P_G="0.99" beta_NT="0.584" beta_FA="0.325"/>
        <limits minLength="1" minWidth="0.05" maxWidth="0.8"/>
      </kind>
    </landmarks>
  </sensor>

  <sensor id="4" name="fisheye_rear" latency="0.050" rate="30" enabled="true">
    <position x="-1.1" y="0" z="0.785" roll="0" pitch="0" yaw="180"/>
    <fov type="polygon">
      <point x="-7.1" y="-3"/>
      <point x="-1.1" y="-3"/>
      <point x="-1.1" y="3"/>
      <point x="-7.1" y="3"/>
    </fov>
    <errorModel type="camera" focal_px="370" sigma_px="1"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.837" P_G="0.99" beta_NT="0.77" beta_FA="0.244"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PL">
        <sprt P_D="0.767" P_G="0.99" beta_NT="0.601" beta_FA="0.343"/>
        <limits minLength="1" minWidth="0.05" maxWidth="0.8"/>
      </kind>
    </landmarks>
  </sensor>

  <!-- Side fisheyes in the mirrors. -->
  <sensor id="5" name="fisheye_left" latency="0.050" rate="30" enabled="true">
    <position x="2.0" y="1.0" z="0.97" roll="0" pitch="0" yaw="90"/>
    <fov type="polygon">
      <point x="-5" y="1"/>
      <point x="9" y="1"/>
      <point x="9" y="4"/>
      <point x="-5" y="4"/>
    </fov>
    <errorModel type="camera" focal_px="370" sigma_px="1"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.846" P_G="0.99" beta_NT="0.784" beta_FA="0.224"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PL">
        <sprt P_D="0.735" P_G="0.99" beta_NT="0.704" beta_FA="0.334"/>
        <limits minLength="1" minWidth="0.05" maxWidth="0.8"/>
      </kind>
    </landmarks>
  </sensor>

  <sensor id="6" name="fisheye_right" latency="0.050" rate="30" enabled="true">
    <position x="2.0" y="-1.0" z="0.97" roll="0" pitch="0" yaw="-90"/>
    <fov type="polygon">
      <point x="-5" y="-4"/>
      <point x="9" y="-4"/>
      <point x="9" y="-1"/>
      <point x="-5" y="-1"/>
    </fov>
    <errorModel type="camera" focal_px="370" sigma_px="1"/>
    <landmarks>
      <kind name="DL">
        <sprt P_D="0.812" P_G="0.99" beta_NT="0.752" beta_FA="0.19"/>
        <limits minLength="0.3" maxLength="8" minWidth="0.05" maxWidth="0.8"/>
      </kind>
      <kind name="PL">
        <sprt P_D="0.736" P_G="0.99" beta_NT="0.624" beta_FA="0.321"/>
        <limits minLength="1" minWidth="0.05" maxWidth="0.8"/>
      </kind>
    </landmarks>
  </sensor>

  <!-- Algorithm settings: the defaults of spec §15, written out so that this file documents
       them, except the position update of PO and DL: covariance_weighted (method 6, spec §6.6
       [beyond]) instead of the arithmetic mean. This car mixes a lidar whose lateral error grows
       to about 1 m at 20 m with fisheyes that see the same dash to a few centimetres; the
       arithmetic mean weights both alike while the least-squares covariance trusts the
       fisheyes, so the track becomes overconfident, the next fisheye measurement falls outside
       the gate and the dash is mapped twice. Measured on a 3 km procedural drive: DL precision
       0.69 (arithmetic mean) vs 0.95 (covariance-weighted), recall 0.99 vs 0.98. -->
  <sprt alpha="0.01" beta="0.01" l0="rates" llrMaxFactor="2" distanceDependent="false"/>
  <association gate="elliptic" P_G="0.99" rectX="1" rectY="1" covariance="innovation"
               optimal="false" plGate="0.75" plWidthGate="0.08"/>
  <tfm horizon="-10" rdpTolerance="0.05">
    <positionUpdate PO="covariance_weighted" DL="covariance_weighted" PL="exponential"
                    exponentialAlpha="0.5"/>
    <motionNoise sigmaPerMetre="0.02" degPerDegree="0.1"/>
  </tfm>
  <plm fMin="200" fMax="1000" epsMin="0.2" epsMax="2" kappa="0.05" smoothingAlpha="0.8"
       nu="0.001" s0="0.02" kS="0.03" psi0Deg="0.1" kPsi="0.05" initHeadingSigmaDeg="2"
       mapRadius="60" sampler="halton" rate="10" beliefWeighting="false"/>
  <seed>0</seed>
</vehicle>
