<?xml version="1.0" encoding="UTF-8"?>
<commonRoad timeStepSize="0.1" commonRoadVersion="2031x" author="trajpred tests" affiliation="trajpred" source="synthetic" benchmarkID="ZAM_Version-1_1_T-1" date="2026-12-15">
  <location><geoNameId>-999</geoNameId><gpsLatitude>999</gpsLatitude><gpsLongitude>999</gpsLongitude></location>
  <scenarioTags><urban/></scenarioTags>
  <lanelet id="1">
    <leftBound><point><x>0</x><y>1.75</y></point><point><x>50</x><y>1.75</y></point><point><x>100</x><y>1.75</y></point><lineMarking>solid</lineMarking></leftBound>
    <rightBound><point><x>0</x><y>-1.75</y></point><point><x>50</x><y>-1.75</y></point><point><x>100</x><y>-1.75</y></point><lineMarking>dashed</lineMarking></rightBound>
    <trafficSignRef ref="900"/>
  </lanelet>
  <trafficSign id="900"><trafficSignElement><trafficSignID>274</trafficSignID><additionalValue>13.9</additionalValue></trafficSignElement><position><point><x>0</x><y>3</y></point></position><virtual>true</virtual></trafficSign>
</commonRoad>
