#!/usr/bin/env bash
# Run the node graph with every node on a "host" of its own: one Linux network namespace per
# node, linked by veth pairs to a bridge in a namespace of its own, Cyclone DDS finding its
# peers by unicast (multicast off). The same setup as several machines on one LAN.
#
#   sudo -E tools/netns_graph.sh [options] [-- EXTRA_LEARNER_ROS_ARGS...]
#   sudo -E tools/netns_graph.sh --deploy RUN_DIR [options]
#
# Needs root, iproute2, a sourced ROS 2 Jazzy with rmw_cyclonedds_cpp and a built (sourced)
# stl_pi2_ros. The nodes run with `ros2 run --prefix PYTHON`, the python3 on PATH by default, so
# they use the interpreter that has numba and the other dependencies (a virtualenv, say) even
# when the installed executables' shebang names another one.
#
# Options:
#   --out DIR           run directory of the learner (default runs/netns-<scenario>-s<seed>);
#                       with --deploy, where verdict.json (and the logs) go (default
#                       runs/netns-deploy-<scenario>)
#   --deploy RUN_DIR    run the deployment graph of a trained run instead of the training: as
#                       `deploy.launch.py run_dir:=RUN_DIR plant:=true lockstep:=true
#                       noise:=false` starts it, the monitor, one deploy controller per robot
#                       and the plant, each on a host of its own, and a `verdict` host that
#                       waits for the monitor's verdict (`ros2 topic echo --once`; with
#                       --security in the observer enclave) and writes it to OUT/verdict.json.
#                       The script ends when the verdict is in (exit 0) or with --timeout; the
#                       robots come from RUN_DIR/scenario.yaml (--scenario is ignored)
#   --scenario FILE     a path, or a file in the package's config/ (default consensus.yaml)
#   --params-file FILE  node parameters for every node (default: none; the nodes' defaults)
#   --iterations K, --samples N, --seed S    the learner's parameters (default: the scenario's)
#   --run-id ID         the learner's run_id (default 1: a fixed id, deterministic messages)
#   --param NAME:=VALUE a parameter for every node, e.g. --param learning:=robots (repeatable)
#   --ros-arg ARG       a raw ROS argument for every node (repeatable)
#   --shards S          S simulators, each with its own controllers, in /shard_<k> (k = 0..S-1);
#                       the learner gets -p shards:=S (issue 7 part 3; S = 1 is today's graph)
#   --nodes FILE        the node list, one line per node: ROLE EXECUTABLE [ROS-ARGS...]
#                       (a ROLE `learner` is required; `#` starts a comment); overrides
#                       the list made from the scenario's robots and --shards
#   --python PY         the interpreter of the nodes (default: python3 on PATH)
#   --domain-id D       ROS_DOMAIN_ID inside the namespaces (default 0)
#   --subnet A.B.C      the private /24 of the namespaces (default 10.231.7)
#   --keep-logs         keep every node's output, ROS log and Cyclone XML in DIR/logs/, and
#                       each node's bridge-port counters (bytes sent and received) in
#                       DIR/logs/bridge_traffic.txt
#   --dry-run           print the node list and each node's command, then exit (no root needed)
#   --timeout SEC       kill the graph if the learner (with --deploy: the verdict) has not
#                       exited after SEC (default: none)
#   --loss PCT          drop PCT % (an integer 0..100) of the UDP packets every node's host
#                       sends on its eth0, at random: an nftables rule inside each node's
#                       namespace (`numgen random mod 100 < PCT drop`; these kernels have no
#                       netem); needs nft (nftables). The packets dropped are logged at the end
#                       (and with --keep-logs written to DIR/logs/loss.txt). Default 0: none
#   --security KEYSTORE every node in its own SROS2 enclave of KEYSTORE, /stl_pi2/<node> (its
#                       fully qualified name), with ROS_SECURITY_ENABLE=true and
#                       ROS_SECURITY_STRATEGY=Enforce; make it with `stl-pi2 keystore KEYSTORE
#                       SCENARIO --domain-id D` (the permissions name the domain). With
#                       --nodes, each line gives its own `--enclave ENCLAVE` instead
#   --intruder 'CMD'    run CMD (bash -c) in a namespace of its own on the same bridge, a peer
#                       of every node, without any enclave (no ROS_SECURITY_* variables): a
#                       stranger on the network. It gets SIGTERM with the nodes; its output is
#                       in the logs (intruder.log)
#   -- ARGS...          extra ROS arguments for the learner only (e.g. -p record_every:=-1)
#
# Exit code: the learner's (0 finished, 1 failed, 130 interrupted), with --deploy the verdict
# host's (0: the verdict is in); 2 for bad usage or a
# missing requirement; 3 if something the script created was left behind; 124 on --timeout.
# Whatever happens (success, failure, Ctrl-C, SIGTERM), the nodes are stopped and every
# namespace and link the script created is deleted. It touches no other interface or namespace.
set -uo pipefail

die() { echo "netns_graph: $*" >&2; exit 2; }
log() { echo "netns_graph: $*" >&2; }
((BASH_VERSINFO[0] > 5 || (BASH_VERSINFO[0] == 5 && BASH_VERSINFO[1] >= 1))) \
    || die "needs bash >= 5.1 (wait -n -p), this is $BASH_VERSION"

# ----- options ----------------------------------------------------------------------------------
OUT="" SCENARIO="consensus.yaml" PARAMS_FILE="" ITERATIONS="" SAMPLES="" SEED="" RUN_ID=1
SHARDS=1 NODES_FILE="" PYTHON="" DOMAIN_ID=0 SUBNET="10.231.7" KEEP_LOGS=0 DRY_RUN=0 TIMEOUT=""
LOSS=0 SECURITY="" INTRUDER="" DEPLOY=""
ALL_ARGS=() LEARNER_ARGS=()
need() { [[ $# -ge 2 ]] || die "$1 needs a value"; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --out) need "$@"; OUT=$2; shift 2 ;;
        --scenario) need "$@"; SCENARIO=$2; shift 2 ;;
        --params-file) need "$@"; PARAMS_FILE=$2; shift 2 ;;
        --iterations) need "$@"; ITERATIONS=$2; shift 2 ;;
        --samples) need "$@"; SAMPLES=$2; shift 2 ;;
        --seed) need "$@"; SEED=$2; shift 2 ;;
        --run-id) need "$@"; RUN_ID=$2; shift 2 ;;
        --param) need "$@"; ALL_ARGS+=(-p "$2"); shift 2 ;;
        --ros-arg) need "$@"; ALL_ARGS+=("$2"); shift 2 ;;
        --shards) need "$@"; SHARDS=$2; shift 2 ;;
        --nodes) need "$@"; NODES_FILE=$2; shift 2 ;;
        --python) need "$@"; PYTHON=$2; shift 2 ;;
        --domain-id) need "$@"; DOMAIN_ID=$2; shift 2 ;;
        --subnet) need "$@"; SUBNET=$2; shift 2 ;;
        --timeout) need "$@"; TIMEOUT=$2; shift 2 ;;
        --loss) need "$@"; LOSS=$2; shift 2 ;;
        --security) need "$@"; SECURITY=$2; shift 2 ;;
        --intruder) need "$@"; INTRUDER=$2; shift 2 ;;
        --deploy) need "$@"; DEPLOY=$2; shift 2 ;;
        --keep-logs) KEEP_LOGS=1; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        --) shift; LEARNER_ARGS=("$@"); break ;;
        -h|--help) sed -n '2,/^set -uo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
done

is_uint() { [[ $1 =~ ^[0-9]+$ ]]; }
for pair in "iterations:$ITERATIONS" "samples:$SAMPLES" "seed:$SEED"; do
    v=${pair#*:}
    [[ -z $v ]] || is_uint "$v" || die "--${pair%%:*} = '$v': expected a non-negative integer"
done
is_uint "$RUN_ID" && ((RUN_ID >= 1)) || die "--run-id = '$RUN_ID': expected an integer >= 1"
is_uint "$SHARDS" && ((SHARDS >= 1)) || die "--shards = '$SHARDS': expected an integer >= 1"
is_uint "$DOMAIN_ID" && ((DOMAIN_ID <= 232)) || die "--domain-id = '$DOMAIN_ID': expected 0..232"
[[ $SUBNET =~ ^(10|172|192)\.[0-9]{1,3}\.[0-9]{1,3}$ ]] \
    || die "--subnet = '$SUBNET': expected the first three octets of a private /24, e.g. 10.231.7"
[[ -z $TIMEOUT ]] || is_uint "$TIMEOUT" || die "--timeout = '$TIMEOUT': expected seconds"
is_uint "$LOSS" && ((10#$LOSS <= 100)) \
    || die "--loss = '$LOSS': expected an integer percentage 0..100"
LOSS=$((10#$LOSS))
[[ -z $PARAMS_FILE || -f $PARAMS_FILE ]] || die "--params-file '$PARAMS_FILE': no such file"
[[ -z $PARAMS_FILE ]] || PARAMS_FILE=$(realpath "$PARAMS_FILE")
if [[ -n $SECURITY ]]; then
    [[ -d $SECURITY/enclaves ]] || die "--security '$SECURITY': not an SROS2 keystore (make it with: stl-pi2 keystore DIR SCENARIO)"
    SECURITY=$(realpath "$SECURITY")
fi
PYTHON=$(command -v "${PYTHON:-python3}") || die "--python '${PYTHON:-python3}': not found"
if [[ -n $DEPLOY ]]; then
    [[ -z $NODES_FILE ]] || die "--deploy and --nodes: give one node list"
    [[ -f $DEPLOY/scenario.yaml ]] || die "--deploy '$DEPLOY': no scenario.yaml (expected the run directory of 'stl-pi2 train')"
    DEPLOY=$(realpath "$DEPLOY")
    SCENARIO=$DEPLOY/scenario.yaml
fi

# ----- the node list (from a file, or from the scenario's robots below) --------------------
ROLES=() EXES=() NODE_ARGS=()     # NODE_ARGS[i]: the node's own ROS args, one string, unquoted
ENCLAVES=()                       # ENCLAVES[i]: node i's enclave with --security (or empty)
if [[ -n $NODES_FILE ]]; then
    [[ -f $NODES_FILE ]] || die "--nodes '$NODES_FILE': no such file"
    while read -r role exe rest; do
        [[ -z $role || $role == \#* ]] && continue
        [[ $role =~ ^[A-Za-z0-9_]+([-.][A-Za-z0-9_]+)*$ ]] \
            || die "--nodes: role '$role': expected letters, digits, '_', '-' and '.'"
        [[ -n $exe ]] || die "--nodes: role '$role' has no executable"
        ROLES+=("$role") EXES+=("$exe") NODE_ARGS+=("${rest%%#*}") ENCLAVES+=("")
    done <"$NODES_FILE"
    [[ " ${ROLES[*]} " == *" learner "* ]] || die "--nodes '$NODES_FILE' has no role 'learner'"
fi

# ----- the scenario ---------------------------------------------------------------------------
if [[ -f $SCENARIO ]]; then
    SCENARIO=$(realpath "$SCENARIO")
else
    command -v ros2 >/dev/null \
        || die "--scenario '$SCENARIO': no such file (and no ros2 on PATH to look in the package's config/)"
    prefix=$(ros2 pkg prefix stl_pi2_ros 2>/dev/null) \
        || die "--scenario '$SCENARIO': no such file, and ros2 does not find the package stl_pi2_ros to look in its config/ (build it and source its install/)"
    for cand in "$prefix/share/stl_pi2_ros/config/$SCENARIO" \
                "$prefix/share/stl_pi2_ros/config/$SCENARIO.yaml"; do
        [[ -f $cand ]] && { SCENARIO=$cand; break; }
    done
    [[ -f $SCENARIO ]] || die "--scenario '$SCENARIO': no such file, nor in $prefix/share/stl_pi2_ros/config"
fi
# name and robots through the package itself, so the list follows the scenario file
read -r SCEN_NAME ROBOTS < <("$PYTHON" -c '
import sys
from stl_pi2_ros import load_scenario
s = load_scenario(sys.argv[1])
print(s.name, *s.robots)' "$SCENARIO") \
    || die "cannot read the robots of $SCENARIO with $PYTHON (see --python)"
read -r -a ROBOTS <<<"$ROBOTS"
if [[ -n $DEPLOY ]]; then
    [[ -n $OUT ]] || OUT="runs/netns-deploy-$SCEN_NAME"
else
    [[ -n $OUT ]] || OUT="runs/netns-$SCEN_NAME-s${SEED:-0}"
fi
OUT=$(realpath -m "$OUT")

# a node's own remaps, from the package's names (deploy/names.py): NAME ARGS per line
remaps_of() {
    "$PYTHON" -c '
import sys
from stl_pi2_ros.deploy.names import controller_remaps, monitor_remaps
print("monitor", *(f"-r {a}:={b}" for a, b in monitor_remaps()))
for r in sys.argv[1:]:
    print(r, *(f"-r {a}:={b}" for a, b in controller_remaps(r)))' "$@"
}
MAIN_ROLE=learner
if [[ -n $DEPLOY ]]; then
    # deploy.launch.py plant:=true lockstep:=true noise:=false (holonomic): the controllers on
    # the plant's /clock, the plant adds the drift, the monitor acknowledges every step
    declare -A REMAPS=()
    while read -r name rest; do REMAPS[$name]=$rest; done < <(remaps_of "${ROBOTS[@]}")
    [[ -n ${REMAPS[monitor]:-} ]] || die "cannot read the deployment's names with $PYTHON"
    common="-p run_dir:=$DEPLOY -p use_sim_time:=true -p sync:=true"
    ROLES+=(monitor) EXES+=(monitor) ENCLAVES+=(/stl_pi2/monitor)
    NODE_ARGS+=("$common ${REMAPS[monitor]}")
    for robot in "${ROBOTS[@]}"; do
        ROLES+=("$robot") EXES+=(deploy_controller) ENCLAVES+=("/stl_pi2/$robot/deploy_controller")
        NODE_ARGS+=("-r __ns:=/$robot -p robot:=$robot $common -p add_drift:=false -p autostart:=true ${REMAPS[$robot]}")
    done
    ROLES+=(plant) EXES+=(plant) ENCLAVES+=(/stl_pi2/plant)
    NODE_ARGS+=("-p run_dir:=$DEPLOY -p lockstep:=true -p add_drift:=true -p noise:=false")
    ROLES+=(verdict) EXES+=(@verdict) ENCLAVES+=(/stl_pi2/observer) NODE_ARGS+=("")
    MAIN_ROLE=verdict
elif [[ -z $NODES_FILE ]]; then
    for ((k = 0; k < SHARDS; k++)); do
        if ((SHARDS == 1)); then ns="" tag=""; else ns="/shard_$k" tag="shard_$k-"; fi
        ROLES+=("${tag}simulator") EXES+=(simulator) ENCLAVES+=("/stl_pi2$ns/simulator")
        NODE_ARGS+=("${ns:+-r __ns:=$ns}")
        for robot in "${ROBOTS[@]}"; do
            ROLES+=("$tag$robot") EXES+=(controller) ENCLAVES+=("/stl_pi2$ns/$robot/controller")
            NODE_ARGS+=("-r __ns:=$ns/$robot -p robot:=$robot -p use_sim_time:=true")
        done
    done
    ROLES+=(learner) EXES+=(learner) ENCLAVES+=(/stl_pi2/learner)
    NODE_ARGS+=("-p use_sim_time:=true$( ((SHARDS > 1)) && echo " -p shards:=$SHARDS")")
fi
INTRUDER_I=-1
if [[ -n $INTRUDER ]]; then
    [[ " ${ROLES[*]} " != *" intruder "* ]] || die "--intruder: the node list has a role 'intruder'"
    INTRUDER_I=${#ROLES[@]}
    ROLES+=(intruder) EXES+=(-) NODE_ARGS+=("") ENCLAVES+=("")
fi
if [[ -n $SECURITY ]]; then
    for i in "${!ROLES[@]}"; do
        e=${ENCLAVES[$i]}
        [[ -z $e ]] || [[ -f $SECURITY/enclaves$e/permissions.p7s ]] \
            || die "--security '$SECURITY' has no enclave $e (make it with: stl-pi2 keystore $SECURITY SCENARIO)"
    done
fi
MAIN=-1          # the node the script waits for: the learner, or the verdict host
for i in "${!ROLES[@]}"; do [[ ${ROLES[$i]} == "$MAIN_ROLE" ]] && MAIN=$i; done
((MAIN >= 0)) || die "the node list has no role '$MAIN_ROLE'"
((${#ROLES[@]} <= 250)) || die "${#ROLES[@]} nodes: at most 250 fit the /24"
learner_own=(-p "run_id:=$RUN_ID" -p "out_dir:=$OUT")
[[ -z $SEED ]] || learner_own+=(-p "seed:=$SEED")
[[ -z $ITERATIONS ]] || learner_own+=(-p "iterations:=$ITERATIONS")
[[ -z $SAMPLES ]] || learner_own+=(-p "samples:=$SAMPLES")

# the full command of node i, in CMD
command_of() {
    local i=$1 own
    if ((i == INTRUDER_I)); then
        CMD=(bash -c "$INTRUDER")
        return
    fi
    if [[ ${EXES[$i]} == @verdict ]]; then
        # ros2 topic echo takes no --ros-args: its enclave comes from
        # ROS_SECURITY_ENCLAVE_OVERRIDE (start_node)
        CMD=(ros2 topic echo --once --no-daemon --full-length --field data
             --qos-durability transient_local --qos-reliability reliable
             /monitor/verdict std_msgs/msg/String)
        return
    fi
    read -r -a own <<<"${NODE_ARGS[$i]}"
    CMD=(ros2 run --prefix "$PYTHON" stl_pi2_ros "${EXES[$i]}" --ros-args)
    [[ -z $SECURITY || -z ${ENCLAVES[$i]} ]] || CMD+=(--enclave "${ENCLAVES[$i]}")
    [[ -z $PARAMS_FILE ]] || CMD+=(--params-file "$PARAMS_FILE")
    [[ -n $DEPLOY ]] || CMD+=(-p "scenario:=$SCENARIO")
    CMD+=("${own[@]}" "${ALL_ARGS[@]}")
    ((i != MAIN)) || [[ -n $DEPLOY ]] || CMD+=("${learner_own[@]}" "${LEARNER_ARGS[@]}")
}
address_of() { echo "$SUBNET.$(($1 + 1))"; }

if ((DRY_RUN)); then
    echo "scenario $SCEN_NAME ($SCENARIO), robots ${ROBOTS[*]}, ${#ROLES[@]} nodes, out $OUT, loss $LOSS %${SECURITY:+, keystore $SECURITY}"
    for i in "${!ROLES[@]}"; do
        command_of "$i"
        printf '%s %s:' "${ROLES[$i]}" "$(address_of "$i")"
        printf ' %q' "${CMD[@]}"
        echo
    done
    exit 0
fi

# ----- requirements -----------------------------------------------------------------------------
(($(id -u) == 0)) || die "needs root (network namespaces): run it with sudo -E"
command -v ip >/dev/null || die "no 'ip': install iproute2"
command -v ros2 >/dev/null || die "no ros2 on PATH: source ROS 2 Jazzy and the package"
ros2 pkg prefix stl_pi2_ros >/dev/null 2>&1 || die "ros2 does not find stl_pi2_ros: build and source it"
ros2 pkg prefix rmw_cyclonedds_cpp >/dev/null 2>&1 || die "rmw_cyclonedds_cpp is not installed"
((LOSS == 0)) || command -v nft >/dev/null || die "--loss needs nft: install nftables"
mkdir -p "$OUT" || die "cannot create --out '$OUT'"

# ----- teardown, armed before anything is created ------------------------------------------------
PREFIX="stlpi2-$$"
BRIDGE_NS="$PREFIX-bridge"
WORK=$(mktemp -d "/tmp/$PREFIX.XXXXXX") || die "mktemp failed"
CREATED=()        # namespaces this script has created, in order
PIDS=()           # PIDS[i]: node i's process (leader of its own session and process group)
STATUS=""         # exit code decided so far
TORN_DOWN=0
TIMER=""          # the --timeout sleep

stop_nodes() {
    local pid alive t
    for pid in "${PIDS[@]}"; do [[ -n $pid ]] && kill -TERM -- "-$pid" 2>/dev/null; done
    for ((t = 0; t < 100; t++)); do        # 10 s for the learner to close its run directory
        alive=0
        for pid in "${PIDS[@]}"; do [[ -n $pid ]] && kill -0 -- "-$pid" 2>/dev/null && alive=1; done
        ((alive)) || break
        sleep 0.1
    done
    for pid in "${PIDS[@]}"; do
        if [[ -n $pid ]] && kill -0 -- "-$pid" 2>/dev/null; then
            log "process group $pid did not stop after SIGTERM: SIGKILL"
            kill -KILL -- "-$pid" 2>/dev/null
        fi
    done
    for pid in "${PIDS[@]}"; do [[ -n $pid ]] && wait "$pid" 2>/dev/null; done
    wait 2>/dev/null        # the tee of the learner's output
}

teardown() {
    ((TORN_DOWN)) && return
    TORN_DOWN=1
    trap '' INT TERM HUP
    [[ -z $TIMER ]] || kill "$TIMER" 2>/dev/null
    stop_nodes
    local i ns left
    if ((LOSS)) && ((${#CREATED[@]})); then
        # the drop rule's counter of every node's host, before the namespaces go
        local dropped total=0
        for i in "${!PIDS[@]}"; do
            dropped=$(ip netns exec "$PREFIX-${ROLES[$i]}" nft list chain inet stlpi2_loss out \
                      2>/dev/null | grep -o 'packets [0-9]*' | head -n1 | cut -d' ' -f2)
            echo "${ROLES[$i]} dropped ${dropped:-?} UDP packets"
            total=$((total + ${dropped:-0}))
        done >"$WORK/loss.txt"
        echo "total dropped $total UDP packets at $LOSS %" >>"$WORK/loss.txt"
        log "loss $LOSS %: $total UDP packets dropped in all"
    fi
    if ((KEEP_LOGS)) && ((${#CREATED[@]})); then
        # what each node sent (RX of its bridge port) and received (TX), for the bandwidth figures
        for i in "${!PIDS[@]}"; do
            echo "${ROLES[$i]} $(address_of "$i") v$i"
            ip -n "$BRIDGE_NS" -s link show "v$i" 2>/dev/null
        done >"$WORK/bridge_traffic.txt"
    fi
    for i in "${!PIDS[@]}"; do ip -n "$BRIDGE_NS" link del "v$i" 2>/dev/null; done
    ip -n "$BRIDGE_NS" link del br0 2>/dev/null
    for ((i = ${#CREATED[@]} - 1; i >= 0; i--)); do
        ns=${CREATED[$i]}
        ip netns pids "$ns" 2>/dev/null | xargs -r kill -KILL 2>/dev/null
        ip netns del "$ns" 2>/dev/null || log "could not delete namespace $ns"
    done
    if ((KEEP_LOGS)); then
        mkdir -p "$OUT/logs" && cp -r "$WORK/." "$OUT/logs/" && log "logs in $OUT/logs"
    elif [[ ${STATUS:-1} != 0 ]]; then
        for f in "$WORK"/*.log; do
            [[ -f $f ]] || continue
            echo "----- last lines of $(basename "$f" .log) -----" >&2
            tail -n 15 "$f" >&2
        done
    fi
    rm -rf "$WORK"
    left=$(ip netns list 2>/dev/null | awk '{print $1}' | grep -F -- "$PREFIX-" || true)
    if [[ -n $left ]]; then
        log "left behind: $left"
        STATUS=3
    fi
}
on_exit() { local rc=$?; [[ -n $STATUS ]] || STATUS=$rc; teardown; exit "$STATUS"; }
on_signal() { log "$1: stopping the graph"; STATUS=$2; exit "$2"; }
trap on_exit EXIT
trap 'on_signal SIGINT 130' INT
trap 'on_signal SIGTERM 143' TERM
trap 'on_signal SIGHUP 129' HUP

# ----- the network --------------------------------------------------------------------------------
new_ns() { ip netns add "$1" || die "ip netns add $1 failed"; CREATED+=("$1"); }

new_ns "$BRIDGE_NS"
ip -n "$BRIDGE_NS" link add br0 type bridge || die "cannot create the bridge"
ip -n "$BRIDGE_NS" link set br0 up
PEERS=""
for i in "${!ROLES[@]}"; do PEERS+="      <Peer address=\"$(address_of "$i")\"/>"$'\n'; done
for i in "${!ROLES[@]}"; do
    ns="$PREFIX-${ROLES[$i]}"
    new_ns "$ns"
    # both ends are created inside namespaces: the host's own interfaces are never touched
    ip -n "$BRIDGE_NS" link add "v$i" type veth peer name eth0 netns "$ns" \
        || die "cannot create the veth pair of ${ROLES[$i]}"
    ip -n "$BRIDGE_NS" link set "v$i" master br0 up
    ip -n "$ns" link set lo up
    ip -n "$ns" addr add "$(address_of "$i")/24" dev eth0 && ip -n "$ns" link set eth0 up \
        || die "cannot bring up the address of ${ROLES[$i]}"
    if ((LOSS)); then
        # the table lives in the namespace and goes with it
        ip netns exec "$ns" nft -f - <<EOF || die "cannot add the loss rule of ${ROLES[$i]}"
table inet stlpi2_loss {
    chain out {
        type filter hook output priority 0; policy accept;
        oifname "eth0" meta l4proto udp numgen random mod 100 < $LOSS counter drop
    }
}
EOF
    fi
    cat >"$WORK/${ROLES[$i]}.cyclonedds.xml" <<EOF
<?xml version="1.0" encoding="UTF-8"?>
<!-- ${ROLES[$i]} at $(address_of "$i"): only eth0, no multicast, every node a unicast peer -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface name="eth0"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <Peers>
$PEERS      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
EOF
done

# ----- the nodes ------------------------------------------------------------------------------------
start_node() {
    local i=$1 role=${ROLES[$1]}
    local envs=(env -u ROS_AUTOMATIC_DISCOVERY_RANGE -u ROS_STATIC_PEERS -u ROS_LOCALHOST_ONLY
                -u ROS_SECURITY_ENABLE -u ROS_SECURITY_STRATEGY -u ROS_SECURITY_KEYSTORE
                -u ROS_SECURITY_ENCLAVE_OVERRIDE
                RMW_IMPLEMENTATION=rmw_cyclonedds_cpp ROS_DOMAIN_ID="$DOMAIN_ID"
                CYCLONEDDS_URI="file://$WORK/$role.cyclonedds.xml"
                ROS_LOG_DIR="$WORK/ros/$role" PYTHONUNBUFFERED=1)
    if [[ -n $SECURITY && -n ${ENCLAVES[$i]} ]]; then
        envs+=(ROS_SECURITY_ENABLE=true ROS_SECURITY_STRATEGY=Enforce
               ROS_SECURITY_KEYSTORE="$SECURITY" ROS_SECURITY_ENCLAVE_OVERRIDE="${ENCLAVES[$i]}")
    fi
    command_of "$i"
    echo "${CMD[*]}" >"$WORK/$role.log"
    # setsid: a session and process group of its own, so that one kill reaches `ros2 run` and
    # the node it starts, and the terminal's Ctrl-C reaches only this script (which stops the
    # nodes); the tee of the learner's output ignores it, so the learner can still write
    # while it closes its run directory
    if ((i == MAIN)); then
        setsid ip netns exec "$PREFIX-$role" "${envs[@]}" "${CMD[@]}" \
            > >(trap '' INT; exec tee -a "$WORK/$role.log") 2>&1 </dev/null &
    else
        setsid ip netns exec "$PREFIX-$role" "${envs[@]}" "${CMD[@]}" \
            >>"$WORK/$role.log" 2>&1 </dev/null &
    fi
    PIDS[$i]=$!
}

log "scenario $SCEN_NAME, ${#ROLES[@]} nodes in namespaces $PREFIX-*, subnet $SUBNET.0/24," \
    "domain $DOMAIN_ID, run_id $RUN_ID, out $OUT"
T0_US=${EPOCHREALTIME/./}
for i in "${!ROLES[@]}"; do ((i == MAIN)) || start_node "$i"; done
start_node "$MAIN"
if [[ -n $TIMEOUT ]]; then
    sleep "$TIMEOUT" &
    TIMER=$!
fi

# wait for the learner (or the verdict); report any node that exits before it (the learner
# then times out and fails on its own: it never waits forever; the verdict host waits for
# --timeout)
WAITING=("${PIDS[@]}" $TIMER)
while :; do
    finished=""
    wait -n -p finished "${WAITING[@]}"
    rc=$?
    [[ -n $finished ]] || continue           # a trap interrupted the wait
    [[ $finished != "${PIDS[$MAIN]}" ]] || break
    if [[ $finished == "$TIMER" ]]; then
        TIMER=""
        log "the $MAIN_ROLE has not exited after $TIMEOUT s: stopping the graph"
        STATUS=124
        exit 124
    fi
    for i in "${!PIDS[@]}"; do
        [[ ${PIDS[$i]} == "$finished" ]] && log "${ROLES[$i]} exited with code $rc before the $MAIN_ROLE"
    done
    rest=()
    for pid in "${WAITING[@]}"; do [[ $pid == "$finished" ]] || rest+=("$pid"); done
    WAITING=("${rest[@]}")
done
elapsed_us=$(( ${EPOCHREALTIME/./} - T0_US ))
log "$MAIN_ROLE exited with code $rc after $((elapsed_us / 1000000)).$(printf '%03d' $((elapsed_us / 1000 % 1000))) s"
if [[ -n $DEPLOY ]] && ((rc == 0)); then
    # the verdict host's output: its command, the verdict (JSON, one line), then ---
    grep -m1 '^{' "$WORK/verdict.log" >"$OUT/verdict.json" \
        || { log "the verdict host printed no verdict"; rc=1; }
    ((rc)) || log "verdict in $OUT/verdict.json"
fi
STATUS=$rc
exit "$rc"
