/* Preloaded into test programs only when they run under QEMU user mode
 * (platform/aarch64/toolchain.cmake); never part of a flight build.
 *
 * QEMU 7.2 (Debian 12) does not translate setsockopt(IPPROTO_IP,
 * IP_MULTICAST_IF) and fails it with ENOPROTOOPT. Fast DDS sets that option on
 * every UDP sender it opens for a whitelisted interface, and drops the sender
 * when it fails, so no participant would ever discover another. Our
 * participants send no multicast (unicast initial peers, loopback whitelist:
 * platform/dds), so the option has no effect on what they send; the shim
 * reports it as set and passes every other call through to QEMU. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <netinet/in.h>
#include <sys/socket.h>

typedef int (*setsockopt_fn)(int, int, int, const void*, socklen_t);

int setsockopt(int fd, int level, int name, const void* value, socklen_t length) {
  static setsockopt_fn next = 0;
  if (!next) {
    next = (setsockopt_fn)dlsym(RTLD_NEXT, "setsockopt");
  }
  if (level == IPPROTO_IP && name == IP_MULTICAST_IF) {
    return 0;
  }
  return next(fd, level, name, value, length);
}
