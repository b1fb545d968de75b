#!/usr/bin/env bash
# deploy/multihost.sh: a multi-host run on one machine. Each "host" is a network namespace with
# its own mount namespace (a private tmpfs on /dev/shm and on /tmp/iceoryx2, so iceoryx2 shared
# memory stays inside it) running `deploy/local.sh --only host`: a replay shard and its actors.
# The learner runs `deploy/local.sh --only learner` in a namespace of its own and samples every
# shard over gRPC; the actors of every host reach it over gRPC. It waits until the learner's
# local.sh exits (its exit code is multihost.sh's), then stops the hosts and removes everything it
# made. Ctrl-C, SIGTERM or SIGHUP stops the learner, then the hosts, the same way (each role runs
# in a session of its own, so a terminal's Ctrl-C reaches multihost.sh alone).
#
#   deploy/multihost.sh [--hosts N (2)] [--actors-per-host A (1)] [--config FILE] [--run-dir DIR]
#                       [--subnet A.B.C (10.231.7)] [--prefix NAME (exmh)]
#                       [--set section.field=value]... [--no-build] [--debug]
#                       [--token-file FILE] [--restart-backoff S] [--max-restarts N] [--no-tls]
#   deploy/multihost.sh --cleanup [--prefix NAME]
#
# Topology (only the private /24 A.B.C; no default route, no NAT): netns <prefix>-sw holds the
# bridge <prefix>-br; netns <prefix>-ln (the learner, A.B.C.1) and <prefix>-h1..hN (host k,
# A.B.C.(10+k)) are each linked to it by a veth pair (<prefix>-ln / <prefix>-hK inside, the
# bridge port with a "p" after); this namespace gets <prefix>-rt with A.B.C.254 on the bridge, so
# that the hosts' and the learner's gRPC and metrics answer here. Loopback is up in each.
# Ports: replay 50061 on each host, the learner 50062; metrics as local.sh's (replay 9400, the
# learner 9401, actor i 9402 + i), on each namespace's own address.
# Host k: --run-dir <run-dir>/host-k, actors (k-1)*A .. k*A-1 (--actor-id-base), run.actors_max
# N*A+1. The learner: --run-dir <run-dir>/learner. Each role's local.sh output goes to
# <run-dir>/<role>.log, its processes' logs to <run-dir>/<role>/logs/. Every --set goes to every
# process, before multihost.sh's own (addresses, token, TLS: function topology_sets), which win.
#
# Token: a fresh one (openssl rand -hex 32) in <run-dir>/auth-token (mode 600), or --token-file,
# passed to every process as run.auth_token_file (an EXPLORE_AUTH_TOKEN in this environment is
# not passed on). TLS (unless --no-tls): deploy/tls-certs.sh makes a CA and one server
# certificate for every namespace's IP in <run-dir>/tls/, passed to every process as
# run.tls_ca_file, run.tls_cert_file, run.tls_key_file.
# <run-dir>/multihost.env holds KEY=VALUE lines (PREFIX, SUBNET, ROOT_IP, LEARNER_IP, HOST_IPS,
# ports, run dirs, the pids of each role's local.sh, ...) for tests and scripts; HOST_PIDS once
# every host started, LEARNER_PID once the learner did (after the hosts), READY=1 once it answers.
#
# Cleanup: on any exit (an error half-way included) it kills what still runs in its namespaces
# (ip netns pids) and deletes the namespaces, the links and the bridge (mounts go with the mount
# namespaces). After a kill -9 of multihost.sh the local.sh processes get SIGTERM (parent-death
# signal) and stop their processes; `deploy/multihost.sh --cleanup --prefix P` then removes the
# namespaces and links of prefix P (stopping whatever still runs in them). It refuses to start
# while any of its names exist. Needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN), iproute2, unshare,
# setpriv and setsid (util-linux), openssl (for the token and TLS; the token falls back to
# /dev/urandom).
#
# Environment: LOCAL_SH_BIN_DIR=DIR uses prebuilt replay/learner/actor binaries from DIR (no build).
set -Eeuo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
hosts=2
actors_per_host=1
config="$root/configs/default.toml"
run_dir=""
subnet=10.231.7
prefix=exmh
sets=()
build=1
profile=release
token_file=""
restart_backoff=""
max_restarts=""
tls=1
cleanup_only=0
replay_port=50061
learner_port=50062
metrics_port=9400
# Seconds to wait: a role's first start, the learner's and the hosts' ordered stop.
start_timeout_s=120
learner_stop_timeout_s=60
hosts_stop_timeout_s=120

die() { echo "multihost.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --hosts) hosts=${2:?--hosts needs a count}; shift 2 ;;
    --actors-per-host) actors_per_host=${2:?--actors-per-host needs a count}; shift 2 ;;
    --config) config=${2:?--config needs a file}; shift 2 ;;
    --run-dir) run_dir=${2:?--run-dir needs a folder}; shift 2 ;;
    --subnet) subnet=${2:?--subnet needs a /24 prefix such as 10.231.7}; shift 2 ;;
    --prefix) prefix=${2:?--prefix needs a name}; shift 2 ;;
    --set) sets+=("${2:?--set needs section.field=value}"); shift 2 ;;
    --no-build) build=0; shift ;;
    --debug) profile=debug; shift ;;
    --token-file) token_file=${2:?--token-file needs a file}; shift 2 ;;
    --restart-backoff) restart_backoff=${2:?--restart-backoff needs seconds}; shift 2 ;;
    --max-restarts) max_restarts=${2:?--max-restarts needs a count}; shift 2 ;;
    --no-tls) tls=0; shift ;;
    --cleanup) cleanup_only=1; shift ;;
    -h|--help) awk 'NR > 1 && !/^#/ {exit} NR > 1' "$0"; exit 0 ;;
    *) die "unknown argument: $1 (see --help)" ;;
  esac
done
case "$prefix" in ''|*[!a-z0-9]*|[!a-z]*) die "--prefix must be a lower-case letter then letters or digits, got '$prefix'" ;; esac
[ "${#prefix}" -le 8 ] || die "--prefix must be at most 8 characters (link names are at most 15), got '$prefix'"
case "$hosts" in ''|*[!0-9]*) die "--hosts must be a positive integer, got '$hosts'" ;; esac
[ "$hosts" -ge 1 ] && [ "$hosts" -le 243 ] || die "--hosts must be in [1, 243] (addresses .11 .. .253), got $hosts"
case "$actors_per_host" in ''|*[!0-9]*) die "--actors-per-host must be a positive integer, got '$actors_per_host'" ;; esac
[ "$actors_per_host" -ge 1 ] || die "--actors-per-host must be at least 1"
awk -v a="$subnet" 'BEGIN{n=split(a,o,"."); if(n!=3)exit 1; for(i=1;i<=3;i++) if(o[i]!~/^[0-9]+$/||o[i]>255)exit 1}' ||
  die "--subnet must be the first three octets of a /24, such as 10.231.7, got '$subnet'"
case "$restart_backoff" in *[!0-9]*) die "--restart-backoff must be a non-negative integer of seconds, got '$restart_backoff'" ;; esac
case "$max_restarts" in *[!0-9]*) die "--max-restarts must be a non-negative integer, got '$max_restarts'" ;; esac

# Privileges and tools, checked first.
cap_eff=$(awk '/^CapEff:/ {print $2}' /proc/self/status)
# CAP_NET_ADMIN is bit 12, CAP_SYS_ADMIN bit 21.
(( (0x${cap_eff:-0} >> 12 & 1) && (0x${cap_eff:-0} >> 21 & 1) )) ||
  die "needs root (or CAP_NET_ADMIN and CAP_SYS_ADMIN) for network and mount namespaces; run it with sudo"
for tool in ip unshare setpriv setsid; do
  command -v "$tool" > /dev/null || die "needs '$tool' (iproute2, util-linux)"
done
[ "$tls" = 0 ] || command -v openssl > /dev/null || die "needs openssl for the TLS certificates (or --no-tls)"

# Names: every netns and link name starts with the prefix.
ns_switch="$prefix-sw"
ns_learner="$prefix-ln"
bridge="$prefix-br"
root_link="$prefix-rt"
host_ns() { echo "$prefix-h$1"; }
host_ip() { echo "$subnet.$((10 + $1))"; }
learner_ip="$subnet.1"
root_ip="$subnet.254"
# The namespaces of this prefix that exist now (any number of hosts).
ours_netns() {
  ip netns list 2>/dev/null | awk -v p="$prefix" '{n = $1} n == p "-sw" || n == p "-ln" || n ~ "^" p "-h[0-9]+$" {print n}'
}
# The one link it makes here (the others live and die in its namespaces).
ours_links() { ! ip link show "$root_link" > /dev/null 2>&1 || echo "$root_link"; }

# Removes what this prefix made: processes in its namespaces, the namespaces (with their links,
# the bridge and the root side's peer) and the root-side link.
remove_all() {
  local ns p left i
  for ns in $(ours_netns); do
    p=$(ip netns pids "$ns" 2>/dev/null | tr '\n' ' ')
    [ -z "${p// /}" ] || { echo "multihost.sh: killing what still runs in $ns: $p" >&2; kill -KILL $p 2>/dev/null || true; }
  done
  for ((i = 0; i < 50; i++)); do
    left=""
    for ns in $(ours_netns); do left+=$(ip netns pids "$ns" 2>/dev/null | tr '\n' ' '); done
    [ -n "${left// /}" ] || break
    nap 0.1
  done
  [ -z "${left// /}" ] || echo "multihost.sh: warning: still running in the namespaces: $left" >&2
  for ns in $(ours_netns); do
    [ "$ns" = "$ns_switch" ] || ip netns del "$ns" 2>/dev/null || echo "multihost.sh: warning: cannot delete netns $ns" >&2
  done
  ! ip netns list 2>/dev/null | grep -q "^$ns_switch\( \|\$\)" || ip netns del "$ns_switch" 2>/dev/null ||
    echo "multihost.sh: warning: cannot delete netns $ns_switch" >&2
  for p in $(ours_links); do ip link del "$p" 2>/dev/null || true; done
}

exec {nap_fd}<> <(:)
nap() { read -r -t "$1" -u "$nap_fd" _ || true; }

if [ "$cleanup_only" = 1 ]; then
  found="$(ours_netns | tr '\n' ' ')$(ours_links | tr '\n' ' ')"
  if [ -z "${found// /}" ]; then echo "multihost.sh: nothing of prefix $prefix to remove"; exit 0; fi
  echo "multihost.sh: removing $found"
  remove_all
  left="$(ours_netns | tr '\n' ' ')$(ours_links | tr '\n' ' ')"
  [ -z "${left// /}" ] || { echo "multihost.sh: could not remove: $left" >&2; exit 1; }
  echo "multihost.sh: removed"
  exit 0
fi

# Refuse to start over anything of this prefix, or on a subnet in use here.
existing="$(ours_netns | tr '\n' ' ')$(ours_links | tr '\n' ' ')"
[ -z "${existing// /}" ] ||
  die "these already exist: ${existing% } (another run of prefix $prefix, or its leftovers: remove them with deploy/multihost.sh --cleanup --prefix $prefix, or pick another --prefix)"
in_use=$(ip -o -4 addr show | awk -v s="$subnet." '{split($4, a, "/")} index(a[1], s) == 1 {print $2 " " $4}')
in_use+=$(ip -4 route show | awk -v s="$subnet." 'index($1, s) == 1 {print " route " $0}')
[ -z "$in_use" ] || die "subnet $subnet.0/24 is in use here ($in_use); pick another --subnet"

[ -f "$config" ] || die "config file not found: $config"
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
[ -z "$token_file" ] || [ -r "$token_file" ] || die "--token-file: cannot read $token_file"
[ -z "$token_file" ] || token_file=$(cd "$(dirname "$token_file")" && pwd)/$(basename "$token_file")

# Binaries: built once here; every local.sh runs them as built (--no-build).
if [ -n "${LOCAL_SH_BIN_DIR:-}" ]; then
  bin="$LOCAL_SH_BIN_DIR"
else
  bin="$root/target/$profile"
  if [ "$build" = 1 ]; then
    flag=()
    [ "$profile" != release ] || flag=(--release)
    echo "multihost.sh: building ($profile) ..."
    (cd "$root" && cargo build ${flag[@]+"${flag[@]}"} -p replay -p learner -p actor)
  fi
fi
for b in replay learner actor; do
  [ -x "$bin/$b" ] || die "missing binary $bin/$b (build it, or drop --no-build)"
done

if [ -z "$run_dir" ]; then run_dir="$root/runs/multihost-$(date +%Y%m%d-%H%M%S)"; fi
mkdir -p "$run_dir"
run_dir=$(cd "$run_dir" && pwd)
case "$run_dir$config" in *[\'\"\$\`\\]*) die "the run dir and the config path must not hold quotes, \$, \` or \\" ;; esac

# ---- From here on everything made is removed on exit.
declare -A pid=()
names=() # roles started: learner, host-1 .. host-N
stopping=0
alive() { # pid: alive and not a zombie
  local stat
  kill -0 "$1" 2>/dev/null && read -r stat 2>/dev/null < "/proc/$1/stat" || return 1
  stat=${stat##*) }
  [ "${stat%% *}" != Z ]
}
stop_one() { # pid name timeout_s
  local p=$1 name=$2 t=$3 waited=0
  [ -n "$p" ] || return 0
  alive "$p" || { wait "$p" 2>/dev/null || true; return 0; }
  kill -TERM "$p" 2>/dev/null || true
  while alive "$p" && [ "$waited" -lt $((t * 10)) ]; do nap 0.1; waited=$((waited + 1)); done
  if alive "$p"; then echo "multihost.sh: $name did not stop in ${t}s; killing it" >&2; kill -KILL "$p" 2>/dev/null || true; fi
  wait "$p" 2>/dev/null || true
}
stop_hosts() { # all at once, bounded
  local n waited=0 any
  for n in "${names[@]+"${names[@]}"}"; do
    [ "$n" = learner ] || ! alive "${pid[$n]}" || kill -TERM "${pid[$n]}" 2>/dev/null || true
  done
  while :; do
    any=0
    for n in "${names[@]+"${names[@]}"}"; do [ "$n" = learner ] || ! alive "${pid[$n]}" || any=1; done
    [ "$any" = 1 ] && [ "$waited" -lt $((hosts_stop_timeout_s * 10)) ] || break
    nap 0.1; waited=$((waited + 1))
  done
  for n in "${names[@]+"${names[@]}"}"; do
    [ "$n" != learner ] || continue
    if alive "${pid[$n]}"; then echo "multihost.sh: $n did not stop in ${hosts_stop_timeout_s}s; killing it" >&2; kill -KILL "${pid[$n]}" 2>/dev/null || true; fi
    wait "${pid[$n]}" 2>/dev/null || true
  done
}
stop_all() { # the learner, then the hosts
  # (return 0: a bare return in a trap handler returns the status from before the trap.)
  [ "$stopping" = 0 ] || return 0
  stopping=1
  stop_one "${pid[learner]:-}" learner "$learner_stop_timeout_s"
  stop_hosts
  return 0
}
cleanup() {
  local status=$?
  trap '' INT TERM HUP
  trap - ERR
  set +e # remove everything, whatever fails on the way
  stop_all
  remove_all
  local left
  left="$(ours_netns | tr '\n' ' ')$(ours_links | tr '\n' ' ')"
  if [ -n "${left// /}" ]; then
    echo "multihost.sh: could not remove: $left (try deploy/multihost.sh --cleanup --prefix $prefix)" >&2
  else
    echo "multihost.sh: removed the namespaces and links of prefix $prefix"
  fi
  exit "$status"
}
on_signal() { echo "multihost.sh: stopping (signal)"; trap '' INT TERM HUP; set +e; stop_all; exit 130; }
trap cleanup EXIT
trap on_signal INT TERM HUP
trap 'echo "multihost.sh: failed (exit $?) at line $LINENO: $BASH_COMMAND; removing what it made" >&2' ERR

# ---- The network: a bridge in its own namespace, a veth pair per node, one into this namespace.
echo "multihost.sh: making netns $ns_switch (bridge $bridge), $ns_learner, $(host_ns 1)$([ "$hosts" = 1 ] || echo "..$(host_ns "$hosts")") and link $root_link on $subnet.0/24"
ip netns add "$ns_switch"
ip -n "$ns_switch" link set lo up
ip -n "$ns_switch" link add "$bridge" type bridge
ip -n "$ns_switch" link set "$bridge" up
add_node() { # netns ip: a namespace with its link to the bridge
  local ns=$1 address=$2
  ip netns add "$ns"
  ip link add "$ns" netns "$ns" type veth peer name "${ns}p" netns "$ns_switch"
  ip -n "$ns_switch" link set "${ns}p" master "$bridge" up
  ip -n "$ns" link set lo up
  ip -n "$ns" addr add "$address/24" dev "$ns"
  ip -n "$ns" link set "$ns" up
}
add_node "$ns_learner" "$learner_ip"
for ((k = 1; k <= hosts; k++)); do add_node "$(host_ns "$k")" "$(host_ip "$k")"; done
ip link add "$root_link" type veth peer name "${root_link}p" netns "$ns_switch"
ip -n "$ns_switch" link set "${root_link}p" master "$bridge" up
ip addr add "$root_ip/24" dev "$root_link"
ip link set "$root_link" up

# ---- The token, and how it reaches the processes (one place, to switch between file and env).
unset EXPLORE_AUTH_TOKEN
if [ -z "$token_file" ]; then
  token_file="$run_dir/auth-token"
  (umask 077 && { openssl rand -hex 32 2>/dev/null || od -An -tx1 -N32 /dev/urandom | tr -d ' \n'; } > "$token_file.tmp")
  [ "$(wc -c < "$token_file.tmp")" -ge 32 ] || die "could not generate a token into $token_file"
  mv "$token_file.tmp" "$token_file"
fi
# file: --set run.auth_token_file (token_sets); env: EXPLORE_AUTH_TOKEN in every process's
# environment. Not both: the processes refuse that.
token_via=file
token_sets() { # the --set values that give a process the token
  [ "$token_via" != file ] || echo "run.auth_token_file=\"$token_file\""
}
if [ "$token_via" = env ]; then
  EXPLORE_AUTH_TOKEN=$(tr -d '[:space:]' < "$token_file")
  export EXPLORE_AUTH_TOKEN
fi

# ---- TLS: a CA and one server certificate for every namespace's IP (deploy/tls-certs.sh).
tls_dir="$run_dir/tls"
if [ "$tls" = 1 ]; then
  tls_names=("$learner_ip")
  for ((k = 1; k <= hosts; k++)); do tls_names+=("$(host_ip "$k")"); done
  "$root/deploy/tls-certs.sh" "$tls_dir" "${tls_names[@]}" > /dev/null ||
    die "deploy/tls-certs.sh $tls_dir ${tls_names[*]} failed (or use --no-tls)"
fi
tls_sets() { # the --set values for TLS: every server (replay, learner) serves the one certificate
  [ "$tls" = 1 ] || return 0
  echo "run.tls_ca_file=\"$tls_dir/ca.pem\""
  echo "run.tls_cert_file=\"$tls_dir/server.pem\""
  echo "run.tls_key_file=\"$tls_dir/server.key\""
}

# ---- Every --set multihost.sh generates, per role (learner, host-K): addresses, token, TLS.
topology_sets() { # role
  local role=$1 k shards=()
  echo "run.learner_address=\"$learner_ip:$learner_port\""
  echo "run.actors_max=$((hosts * actors_per_host + 1))"
  case "$role" in
    learner)
      for ((k = 1; k <= hosts; k++)); do shards+=("\"$(host_ip "$k"):$replay_port\""); done
      echo "learner.listen_address=\"$learner_ip:$learner_port\""
      echo "run.replay_addresses=[$(IFS=,; echo "${shards[*]}")]" ;;
    host-*)
      echo "replay.listen_address=\"$(host_ip "${role#host-}"):$replay_port\"" ;;
  esac
  token_sets
  tls_sets
}

# ---- The roles: local.sh in a namespace, with private /dev/shm and /tmp/iceoryx2.
write_env() { # [ready]: rewritten as each role starts; a pid key appears once that role started
  local k host_ips=() host_pids=() host_dirs=() kv
  kv() { case "$2" in *[!A-Za-z0-9_./:,@+=-]*) printf "%s='%s'\n" "$1" "$2" ;; *) printf '%s=%s\n' "$1" "$2" ;; esac; }
  for ((k = 1; k <= hosts; k++)); do
    host_ips+=("$(host_ip "$k")"); host_dirs+=("$run_dir/host-$k")
    [ -z "${pid[host-$k]:-}" ] || host_pids+=("${pid[host-$k]}")
  done
  {
    kv PREFIX "$prefix"; kv SUBNET "$subnet"; kv ROOT_IP "$root_ip"; kv ROOT_LINK "$root_link"
    kv SWITCH_NETNS "$ns_switch"; kv BRIDGE "$bridge"
    kv LEARNER_IP "$learner_ip"; kv LEARNER_NETNS "$ns_learner"; kv HOST_IPS "${host_ips[*]}"
    kv HOSTS "$hosts"; kv ACTORS_PER_HOST "$actors_per_host"
    kv REPLAY_PORT "$replay_port"; kv LEARNER_PORT "$learner_port"; kv METRICS_PORT "$metrics_port"
    kv LEARNER_METRICS "$learner_ip:$((metrics_port + 1))"
    kv RUN_DIR "$run_dir"; kv LEARNER_RUN_DIR "$run_dir/learner"; kv HOST_RUN_DIRS "${host_dirs[*]}"
    kv TOKEN_FILE "$token_file"; kv TLS_CA_FILE "$([ "$tls" = 0 ] || echo "$tls_dir/ca.pem")"
    kv MULTIHOST_PID "$$"
    [ "${#host_pids[@]}" != "$hosts" ] || kv HOST_PIDS "${host_pids[*]}"
    [ -z "${pid[learner]:-}" ] || kv LEARNER_PID "${pid[learner]}"
    [ -z "${1:-}" ] || kv READY 1
    for ((k = 1; k <= hosts; k++)); do
      kv "HOST${k}_NETNS" "$(host_ns "$k")"; kv "HOST${k}_IP" "$(host_ip "$k")"
      kv "HOST${k}_RUN_DIR" "$run_dir/host-$k"
      [ -z "${pid[host-$k]:-}" ] || kv "HOST${k}_PID" "${pid[host-$k]}"
      kv "HOST${k}_ACTOR_IDS" "$(((k - 1) * actors_per_host))..$((k * actors_per_host - 1))"
    done
  } > "$run_dir/multihost.env.tmp"
  mv "$run_dir/multihost.env.tmp" "$run_dir/multihost.env"
}
# In the namespace: a mount namespace of its own, tmpfs on /dev/shm and /tmp/iceoryx2, then local.sh.
# setpriv: local.sh gets SIGTERM if multihost.sh dies (even by SIGKILL), and stops its processes.
# setsid: a session of its own, so that a Ctrl-C on the terminal reaches multihost.sh alone, which
# stops the roles in order (the binaries would otherwise get the SIGINT too, all at once).
private_mounts='mount -t tmpfs -o mode=1777 tmpfs /dev/shm && mkdir -p /tmp/iceoryx2 &&
  mount -t tmpfs -o mode=0755 tmpfs /tmp/iceoryx2 && exec "$@"'
start_role() { # role netns ip: starts its local.sh, output to <run-dir>/<role>.log
  local role=$1 ns=$2 address=$3 args=() s
  args=(--config "$config" --run-dir "$run_dir/$role" --no-build --metrics-host "$address" --metrics-port "$metrics_port")
  [ "$profile" = release ] || args+=(--debug)
  [ -z "$restart_backoff" ] || args+=(--restart-backoff "$restart_backoff")
  [ -z "$max_restarts" ] || args+=(--max-restarts "$max_restarts")
  case "$role" in
    learner) args+=(--only learner) ;;
    host-*)
      local k=${role#host-}
      args+=(--only host --actors "$actors_per_host" --actor-id-base $(((k - 1) * actors_per_host))) ;;
  esac
  for s in "${sets[@]+"${sets[@]}"}"; do args+=(--set "$s"); done
  while IFS= read -r s; do args+=(--set "$s"); done < <(topology_sets "$role")
  LOCAL_SH_BIN_DIR="$bin" setpriv --pdeathsig TERM setsid ip netns exec "$ns" \
    unshare --mount --propagation private -- bash -c "$private_mounts" "multihost-$role" \
    "$root/deploy/local.sh" "${args[@]}" > "$run_dir/$role.log" 2>&1 {nap_fd}>&- &
  pid[$role]=$!
  names+=("$role")
  write_env
}
role_failed() { # role why
  echo "multihost.sh: $1 $2; the end of $run_dir/$1.log:" >&2
  tail -n 25 "$run_dir/$1.log" >&2 || true
  exit 1
}
wait_ready() { # role address: local.sh said it runs and the address answers from here
  local role=$1 address=$2 i
  for ((i = 0; i < start_timeout_s * 10; i++)); do
    alive "${pid[$role]}" || role_failed "$role" "failed to start"
    if grep -q '^local.sh: running' "$run_dir/$role.log" 2>/dev/null &&
      (exec 3<>"/dev/tcp/${address%:*}/${address##*:}") 2>/dev/null; then
      return 0
    fi
    nap 0.1
  done
  role_failed "$role" "did not start in $start_timeout_s s (or $address did not answer from this namespace)"
}

for ((k = 1; k <= hosts; k++)); do start_role "host-$k" "$(host_ns "$k")" "$(host_ip "$k")"; done
for ((k = 1; k <= hosts; k++)); do wait_ready "host-$k" "$(host_ip "$k"):$replay_port"; done
start_role learner "$ns_learner" "$learner_ip"
wait_ready learner "$learner_ip:$learner_port"
write_env ready

host_lines() {
  local k a0 a1 m
  for ((k = 1; k <= hosts; k++)); do
    a0=$(((k - 1) * actors_per_host)); a1=$((k * actors_per_host - 1)); m="http://$(host_ip "$k")"
    echo "  host-$k       netns $(host_ns "$k") $(host_ip "$k"), pid ${pid[host-$k]}; replay gRPC $(host_ip "$k"):$replay_port, actors $a0..$a1"
    echo "               metrics $m:$metrics_port/metrics, actors $m:$((metrics_port + 2 + a0))/metrics .. $m:$((metrics_port + 2 + a1))/metrics"
    echo "               logs $run_dir/host-$k.log, $run_dir/host-$k/logs/"
  done
}
cat <<TXT
multihost.sh: running $hosts host(s) x $actors_per_host actor(s) and the learner on $subnet.0/24
  run dir      $run_dir (multihost.env: the addresses, run dirs and pids)
  learner      netns $ns_learner $learner_ip, pid ${pid[learner]}; gRPC $learner_ip:$learner_port, metrics http://$learner_ip:$((metrics_port + 1))/metrics
               logs $run_dir/learner.log, $run_dir/learner/logs/
$(host_lines)
  token        $token_file
  tls          $([ "$tls" = 1 ] && echo "$tls_dir/ (ca.pem; server.pem, server.key for every IP)" || echo "off (--no-tls)")
  this side    $root_link $root_ip; a shell in a host: nsenter -t <pid> -n -m (ip netns exec gives its network only)
TXT

# Until the learner's local.sh exits; a host's local.sh that exits is reported.
declare -A reported=()
while alive "${pid[learner]}"; do
  for ((k = 1; k <= hosts; k++)); do
    if [ -z "${reported[host-$k]:-}" ] && ! alive "${pid[host-$k]}"; then
      status=0
      wait "${pid[host-$k]}" 2>/dev/null || status=$?
      echo "multihost.sh: host-$k's local.sh exited (code $status); see $run_dir/host-$k.log" >&2
      reported[host-$k]=1
    fi
  done
  nap 0.5
done
status=0
wait "${pid[learner]}" 2>/dev/null || status=$?
echo "multihost.sh: the learner's local.sh finished (exit $status); stopping the hosts"
stopping=1
stop_hosts
exit "$status"
