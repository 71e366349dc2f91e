/* libFuzzer target: the configuration reader through its public entry
 * point (rd_config_build with --config naming a file; the file is a memfd
 * holding the input). Kept minimal on purpose: the reader is being moved
 * and reworked (issue 13), and this target only needs rd_config_build.
 * Invariant: it returns 0 or an error with a message; ASan / UBSan do
 * the rest. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#include "rd_config.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	static int fd = -1;
	static char path[64];
	static rd_config c;

	if (fd < 0) {
		fd = memfd_create("fuzz.conf", 0);
		if (fd < 0)
			abort();
		snprintf(path, sizeof path, "/proc/self/fd/%d", fd);
	}
	if (ftruncate(fd, 0) || pwrite(fd, data, size, 0) != (ssize_t)size)
		abort();
	rd_cli cli;
	rd_cli_init(&cli);
	cli.config = path;
	rt_err err = {""};
	int rc = rd_config_build(&c, &cli, &err);
	/* Every error has a message. (That it names the file and line is not
	 * checked yet: the checks made after reading, e.g. of "listen", name
	 * the value but not the file; the reader's rework, issue 13, owns
	 * that.) */
	if (rc && !err.msg[0]) {
		fprintf(stderr, "fuzz_config: an error without a message\n");
		abort();
	}
	return 0;
}
