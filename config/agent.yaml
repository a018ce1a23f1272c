# UMCA agent configuration (installed as /etc/umca/agent.yaml).
# Every key is optional; the value shown is the default unless marked "example".
# Command-line overrides: --vehicle-url, --vehicle-id, --mqtt-host, --mqtt-port, --state-dir.

vehicle:
  # MAVSDK 4 connection URL: udpin://HOST:PORT (listen; PX4 SITL sends to 14540),
  # udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT (ArduPilot SITL: tcpout://127.0.0.1:5760),
  # serial:///dev/ttyACM0:57600 (device and baud rate; the unit file adds the dialout group).
  url: udpin://0.0.0.0:14540
  # Vehicle id in MQTT topics ({prefix}/{id}/...) and the broker user name in the example ACLs.
  # 1-64 characters of [A-Za-z0-9_-].
  id: uav1
  connect_timeout_s: 30      # wait this long for the autopilot's first heartbeat at start-up
  heartbeat_timeout_s: 3     # no heartbeat for this long = link lost (reported; streams asked for again when it is back)
  arm_deadline_s: 60         # retry arming and take-off this long while refused for a passing reason
                             # (EKF, GPS, "PreArm: ..."); a lasting refusal (calibration, battery) ends it at once
  # The no-fly zones are uploaded as an exclusion fence, but the autopilot only enforces it when told to:
  # ArduPilot needs FENCE_ENABLE=1 and the polygon bit (4) in FENCE_TYPE (FENCE_ACTION=0 only reports),
  # PX4 needs GF_ACTION >= 2 (hold; 1 only warns). The status and every plan reply say whether it is
  # enforced (plan.fence.enforced). true: the agent sets those parameters at connect (FENCE_ACTION is left
  # as the pilot set it); false: the parameters are only read.
  enable_fence: false
  # Feasibility before upload: a plan longer than max_range_m, or longer in flight time than the
  # battery allows above its 15% reserve, is refused with the figures. null = the mission's own
  # vehicle.max_range / vehicle.endurance (default endurance 1500 s = 25 min on a full pack).
  max_range_m: null          # example: 12000
  endurance_s: null          # example: 1500

mqtt:
  host: localhost
  port: 1883                 # 8883 is the usual TLS port
  tls:
    enabled: false
    ca_file: null            # example: /etc/umca/ca.crt (null = the system's trust store)
    cert_file: null          # client certificate (needs key_file too), for certificate auth
    key_file: null
    insecure: false          # true skips certificate and host-name checks: bench use only
  # Credentials: leave them out of this file and put them into /etc/umca/agent.env as
  # UMCA_MQTT_USERNAME=uav1 and UMCA_MQTT_PASSWORD=... (the unit reads it; mode 0600).
  # Values here win over the environment.
  username: null
  password: null
  client_id: null            # null = "umca-<vehicle id>"
  keepalive_s: 30            # the broker publishes the "offline" last will ~1.5x this after a silent death
  prefix: umca               # topic prefix; topics are {prefix}/{vehicle id}/events, .../status, ...
  reconnect_min_s: 0.5       # reconnect backoff doubles from min to max after each failed attempt
  reconnect_max_s: 30

agent:
  state_dir: /var/lib/umca   # persisted mission state (systemd StateDirectory=umca)
  domain_file: null          # goal/task domain; null = the packaged config/domain.yaml
  no_safe_plan: hold         # when no safe plan exists: hold (loiter in place) or return_home
  status_interval_s: 1.0     # period of the retained {prefix}/{id}/status message
  max_event_bytes: 65536     # larger inbound events are rejected unread
  upload_retries: 3          # failed mission uploads are retried this often (the old mission stays)
  max_queued_events: 64      # events waiting to be planned; beyond it: reply "rejected" (busy).
                             # pause, resume and return_home have their own lane and are never refused
  log_level: INFO            # DEBUG, INFO, WARNING, ERROR, CRITICAL
  # Baselines for the evaluation (umca experiment); keep the defaults on a vehicle.
  replanning: true           # false: a fixed plan: add/remove target, zone and priority events are rejected
                             # ("fixed plan"), supervision does not replan; pause, resume, return_home still work
  replan_mode: incremental   # full: every replan rebuilds the obstacle graph from scratch (no reuse)

planning:
  ordering: optimal          # optimal (exact up to 13 stops) or distance: the paper's distance sorting alone
                             # (nearest stop first), with the same shortest corner paths
