<?xml version='1.0' encoding='UTF-8'?>
<!-- ftc_ros, a live graph: plotjuggler -l layouts/plotjuggler_live.xml, then start the
     ROS2 Topic Subscriber (same panels as plotjuggler_recording.xml; docs/viewing.md) -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="ftc_ros" containers="1">
   <Container>
    <DockSplitter orientation="-" count="5" sizes="0.2000;0.2000;0.2000;0.2000;0.2000">
     <DockArea name="x1 and its estimate">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/ftc/plant/state/x1/position" color="#1f77b4"/>
       <curve name="/ftc/observer/estimate/xhat1/position" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="u">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/ftc/controller/command/u/effort" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="P(t) against P_th">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/ftc/diagnoser/evaluation/P/position" color="#9467bd"/>
       <curve name="/ftc/diagnoser/evaluation/P_th/position" color="#7f7f7f"/>
      </plot>
     </DockArea>
     <DockArea name="fault flag and active law">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/ftc/fault_detected/data" color="#d62728"/>
       <curve name="/ftc/diagnoser/evaluation/fault/position" color="#ff7f0e"/>
       <curve name="/ftc/plant/fault/data" color="#8c564b"/>
      </plot>
     </DockArea>
     <DockArea name="/diagnostics levels">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/diagnostics/ftc_ros/plant_sim/level" color="#1f77b4"/>
       <curve name="/diagnostics/ftc_ros/observer/level" color="#ff7f0e"/>
       <curve name="/diagnostics/ftc_ros/diagnoser/level" color="#2ca02c"/>
       <curve name="/diagnostics/ftc_ros/controller/level" color="#d62728"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="0"/>
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <selected_topics>
    <topic name="/ftc/plant/state"/>
    <topic name="/ftc/plant/fault"/>
    <topic name="/ftc/observer/estimate"/>
    <topic name="/ftc/diagnoser/evaluation"/>
    <topic name="/ftc/fault_detected"/>
    <topic name="/ftc/controller/command"/>
    <topic name="/ftc/controller/law"/>
    <topic name="/diagnostics"/>
   </selected_topics>
  </plugin>
 </Plugins>
 <previouslyLoaded_Streamer name="ROS2 Topic Subscriber"/>
 <customMathEquations/>
 <snippets/>
</root>
