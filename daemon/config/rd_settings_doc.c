/* rd-settings-doc: the man pages' option lists from the settings table
 * (rd_settings.c), between the markers
 *   .\" settings: begin ...
 *   .\" settings: end
 * of DIR/retargetd.8 (the options) and DIR/retargetd.conf.5 (the [daemon]
 * keys).
 *
 *   rd-settings-doc --check DIR    exit 1, naming the page, if a list differs
 *   rd-settings-doc --update DIR   rewrite the lists
 *   rd-settings-doc 8|5            print a list
 *
 * Built with the daemon, not installed; the man_settings test runs --check.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_settings.h"

#define BEGIN ".\\\" settings: begin"
#define END ".\\\" settings: end"

static char *slurp(const char *path, size_t *n)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		return NULL;
	char *buf = NULL;
	size_t cap = 0;
	FILE *m = open_memstream(&buf, &cap);
	char chunk[4096];
	size_t k;
	while ((k = fread(chunk, 1, sizeof chunk, f)) > 0)
		fwrite(chunk, 1, k, m);
	fclose(f);
	fclose(m);
	*n = cap;
	return buf;
}

/* 0 same, 1 differs (or rewritten), 2 error */
static int page(const char *dir, const char *name, int section, int update)
{
	char path[4096];
	snprintf(path, sizeof path, "%s/%s", dir, name);
	size_t n;
	char *text = slurp(path, &n);
	if (!text) {
		fprintf(stderr, "rd-settings-doc: %s: cannot read\n", path);
		return 2;
	}
	char *b = strstr(text, BEGIN), *e = b ? strstr(b, END) : NULL;
	char *bl = b ? strchr(b, '\n') : NULL;
	if (!b || !e || !bl || bl > e) {
		fprintf(stderr, "rd-settings-doc: %s: no '%s' ... '%s' lines\n", path, BEGIN, END);
		free(text);
		return 2;
	}
	char *gen = NULL;
	size_t gn = 0;
	FILE *m = open_memstream(&gen, &gn);
	rd_settings_man(m, section);
	fclose(m);
	const char *old = bl + 1;
	size_t on = (size_t)(e - old);
	int same = on == gn && !memcmp(old, gen, gn);
	int rc = same ? 0 : 1;
	if (!same && update) {
		FILE *f = fopen(path, "wb");
		if (!f) {
			fprintf(stderr, "rd-settings-doc: %s: cannot write\n", path);
			rc = 2;
		} else {
			fwrite(text, 1, (size_t)(old - text), f);
			fwrite(gen, 1, gn, f);
			fwrite(e, 1, n - (size_t)(e - text), f);
			fclose(f);
			printf("rd-settings-doc: %s rewritten\n", path);
		}
	} else if (!same) {
		fprintf(stderr,
			"rd-settings-doc: %s: the option list differs from daemon/config/rd_settings.c; "
			"run rd-settings-doc --update %s\n",
			path, dir);
	}
	free(gen);
	free(text);
	return rc;
}

int main(int argc, char **argv)
{
	if (argc == 2 && (!strcmp(argv[1], "8") || !strcmp(argv[1], "5"))) {
		rd_settings_man(stdout, atoi(argv[1]));
		return 0;
	}
	if (argc != 3 || (strcmp(argv[1], "--check") && strcmp(argv[1], "--update"))) {
		fprintf(stderr, "usage: rd-settings-doc --check|--update DIR | 8 | 5\n");
		return 2;
	}
	const int update = !strcmp(argv[1], "--update");
	int a = page(argv[2], "retargetd.8", 8, update);
	int b = page(argv[2], "retargetd.conf.5", 5, update);
	if (a == 2 || b == 2)
		return 2;
	return update ? 0 : (a || b);
}
